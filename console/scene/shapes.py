"""The scene's colours and the plain meshes and line sets it draws with (no state, no viser handle kept)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sim2d.task.rings import AMBER as AMBER
from sim2d.task.rings import FLOOR as FLOOR
from sim2d.task.rings import GREEN as GREEN
from sim2d.task.rings import GREY as GREY
from sim2d.task.rings import RED as RED
from sim2d.task.rings import RING_CONTRAST_MIN as RING_CONTRAST_MIN
from sim2d.task.rings import SLACK_TIGHT_S as SLACK_TIGHT_S
from sim2d.task.rings import contrast_ratio as contrast_ratio
from sim2d.task.rings import slack_colour as slack_colour

BLUE = (40, 110, 220)
HIGHLIGHT = (200, 40, 200)
"""The ring (and entity) of the obligation selected in the panel, or clicked in the scene."""
RING_HIT = (0.9, 1.1)
"""Inner and outer radius (a share of the ring's) of the clickable band under each barrier ring: viser's
line segments take no clicks, a mesh does."""

CIRCLE_SEGMENTS = 72


def paint(lines: Any, colour: tuple[int, int, int]) -> None:
    """Recolour line segments with one (3,) uint8 colour, never per vertex. Why: viser's page draws
    per-vertex uint8 colours unnormalised, i.e. white, so a ring recoloured per vertex (red -> amber after a
    fix) vanished on the light floor while the panel said amber."""
    lines.colors = np.array(colour, np.uint8)


def yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def unit_circle(n: int = CIRCLE_SEGMENTS) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n + 1)
    pts = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    return np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)


def annulus(inner: float, outer: float, n: int = CIRCLE_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """A flat ring mesh (unit scale) in the floor plane, both faces."""
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    verts = np.concatenate([np.stack([inner * c, inner * s, 0 * a], 1), np.stack([outer * c, outer * s, 0 * a], 1)])
    i = np.arange(n)
    j = (i + 1) % n
    faces = np.concatenate([np.stack([i, n + i, n + j], 1), np.stack([i, n + j, j], 1)])
    return verts.astype(np.float32), faces.astype(np.uint32)


def cone_mesh(radius: float, height: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], axis=1)
    verts = np.vstack([ring, [[0, 0, height]], [[0, 0, 0]]]).astype(np.float32)
    apex, centre = n, n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces.append((i, j, apex))
        faces.append((j, i, centre))
    return verts, np.array(faces, dtype=np.uint32)
