"""Light render mode on the console side (issue 14 §6): the URDF robot swapped for primitives (and their
joint updates), shadows off, a lower scene rate; and back."""

from __future__ import annotations

from conftest import LAB

from console.app import LIGHT_SCENE_HZ


def test_light_mode_swaps_the_robot_and_lowers_the_scene_rate(make_console):
    app = make_console(LAB, paused=True, urdf=True)
    scene = app.scene
    assert scene.robot_kind == "urdf" and app.render_period() == 1.0 / app.scene_hz
    full = scene.robot
    scene.set_light(True)
    assert app.light and scene.robot is not full and scene.robot_kind.startswith("primitives")
    assert full.vu.show_visual is False
    assert app.render_period() == 1.0 / LIGHT_SCENE_HZ > 1.0 / app.scene_hz
    u0 = scene.robot_updates
    scene.update(app.loop.snapshot())  # the light robot is the one that moves now
    assert scene.robot_updates == u0 + 1
    scene.set_light(False)
    assert scene.robot is full and scene.robot_kind == "urdf" and full.vu.show_visual is True
    assert app.render_period() == 1.0 / app.scene_hz
