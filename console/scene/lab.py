"""The static lab, built once: lights, camera, floor grid and plane, walls, the arena's corner labels."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from console.scene.shapes import FLOOR, yaw_wxyz
from sim2d.robot.pymunk_lab import arena_walls


def build_lab(server: Any, arena: tuple[float, float], world: Any) -> None:
    """Draw the lab of ``arena`` (width, height in m) and ``world``'s walls into ``server``'s scene."""
    s = server.scene
    w, h = arena
    s.set_up_direction("+z")
    # no HDRI environment map: its prefiltering costs a software-WebGL page ~4 s at every load;
    # a hemisphere light keeps the sides of things readable instead
    s.configure_environment_map(hdri=None)
    s.add_light_hemisphere(
        "/lights/hemisphere", sky_color=(255, 255, 255), ground_color=(120, 120, 130), intensity=1.2
    )
    cam = server.initial_camera
    cam.look_at = (w / 2, h / 2, 0.0)
    cam.position = (w / 2, -0.3 * h, 0.6 * max(w, h))  # the whole arena, filling the view
    cam.up = (0.0, 0.0, 1.0)
    # floor lines every 0.5 m (darker every metre) as plain line segments: viser's shader grid makes
    # software-WebGL browsers (headless, GPU-less laptops) unresponsive for many seconds
    fine, major = [], []
    for k in range(int(w / 0.5) + 1):
        (major if k % 2 == 0 else fine).append([[k * 0.5, 0, 0.002], [k * 0.5, h, 0.002]])
    for k in range(int(h / 0.5) + 1):
        (major if k % 2 == 0 else fine).append([[0, k * 0.5, 0.002], [w, k * 0.5, 0.002]])
    for name, segs, colour in (("grid_fine", fine, (215, 215, 215)), ("grid", major, (170, 170, 170))):
        if segs:
            s.add_line_segments(
                f"/floor/{name}", np.array(segs, np.float32), colour, thickness=1.0, thickness_units="screen"
            )
    s.add_box(
        "/floor/plane",
        color=FLOOR,
        dimensions=(w, h, 0.01),
        position=(w / 2, h / 2, -0.006),
        receive_shadow=0.3,
        cast_shadow=False,
    )
    walls = arena_walls(arena) + tuple(getattr(world, "walls", ()))
    for i, wall in enumerate(walls):
        (ax, ay), (bx, by) = wall.a, wall.b
        length = math.hypot(bx - ax, by - ay)
        th = float(getattr(wall, "thickness", 0.1))
        s.add_box(
            f"/walls/{i}",
            color=(160, 160, 170),
            dimensions=(length + th, th, 0.5),
            position=((ax + bx) / 2, (ay + by) / 2, 0.25),
            wxyz=yaw_wxyz(math.atan2(by - ay, bx - ax)),
        )
    s.add_label("/floor/origin", "(0, 0)", position=(0, 0, 0.05), font_screen_scale=0.6)
    s.add_label("/floor/extent", f"({w:g}, {h:g}) m", position=(w, h, 0.05), font_screen_scale=0.6)
