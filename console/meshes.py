"""Light copies of the Stretch URDF's meshes for the page (issue 10 §2: bounded cost per viser client).

The URDF ships 460 k triangles (9.3 MB of GLB, one camera part alone 200 k triangles / 4 MB). Every browser
gets all of it at connect, and a client that stops reading holds its serialized copy of whatever window
it is stuck on. Each mesh is reduced by vertex clustering (vertices snapped to a grid and merged, collapsed
triangles dropped) until it has at most ``MAX_FACES`` triangles: 2 mm cells on the Stretch are below one
pixel at the console's viewing distance, so the robot looks the same, and every mesh message stays a
few tens of KiB (the whole robot ~1.5 MB).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import trimesh

MAX_FACES = 4000
"""Most triangles one light mesh keeps (~70 KiB of GLB)."""
CELL_M = 0.002
"""The finest clustering grid (m); grown until a mesh is within ``MAX_FACES``."""


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering on a ``cell``-sized grid: each occupied cell's vertices become their mean; faces
    that collapse (two corners in one cell) and duplicates go. Orientation of the kept faces is kept."""
    keys = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, inverse, vertices)
    merged /= counts[:, None]
    f = inverse[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    f = f[np.sort(first)]
    used, f = np.unique(f, return_inverse=True)  # drop vertices no face refers to
    return merged[used], f.reshape(-1, 3)


def lighten(mesh: trimesh.Trimesh, max_faces: int = MAX_FACES, cell: float = CELL_M) -> trimesh.Trimesh:
    """A copy of ``mesh`` with at most ``max_faces`` triangles and the same colour or material (the
    mesh itself when it is already that small)."""
    if len(mesh.faces) <= max_faces:
        return mesh
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    # a surface of area A clusters into ~A / cell^2 vertices and twice as many triangles: start there
    cell = max(cell, float(np.sqrt(2.0 * mesh.area / max_faces)))
    while True:
        lv, lf = cluster_vertices(v, f, cell)
        if len(lf) <= max_faces:
            break
        cell *= 1.25
    import trimesh  # Why here: ~1-2 s of import, paid only when a URDF is drawn (never by the primitive robot)

    light = trimesh.Trimesh(lv, lf, process=False)
    light.visual = _same_look(mesh, light)
    return light


def _same_look(source: trimesh.Trimesh, light: trimesh.Trimesh) -> Any:
    """The source's look without per-vertex or per-face data: its material (no texture coordinates
    survive clustering), or its dominant colour on every face."""
    import trimesh

    vis = source.visual
    if isinstance(vis, trimesh.visual.TextureVisuals):
        return trimesh.visual.TextureVisuals(material=vis.material)
    return trimesh.visual.ColorVisuals(light, face_colors=np.asarray(vis.main_color, np.uint8))


def lighten_scene(scene: trimesh.Scene, max_faces: int = MAX_FACES) -> tuple[int, int]:
    """Replace every geometry of ``scene`` (a URDF's visual scene) by its light copy, in place, before
    anything draws it; returns (triangles before, after)."""
    before = after = 0
    for name, mesh in list(scene.geometry.items()):
        light = lighten(mesh, max_faces)
        before, after = before + len(mesh.faces), after + len(light.faces)
        scene.geometry[name] = light
    return before, after
