"""Light render mode on the console side (issue 14 §6): the URDF robot swapped for primitives (and their
joint updates), shadows off (what the page is told), a lower scene rate; and back."""

from __future__ import annotations

from conftest import LAB

from console.app import LIGHT_SCENE_HZ


def test_light_mode_swaps_the_robot_and_lowers_the_scene_rate(make_console, monkeypatch):
    app = make_console(LAB, paused=True, urdf=True)
    scene = app.scene
    lights: list[dict] = []  # what the page is told about its default lights' shadows
    real = scene.server.scene.configure_default_lights
    monkeypatch.setattr(scene.server.scene, "configure_default_lights",
                        lambda **kw: (lights.append(kw), real(**kw))[1])
    assert scene.robot_kind == "urdf" and app.render_period() == 1.0 / app.scene_hz
    full = scene.robot
    scene.set_light(True)
    assert app.light and scene.robot is not full and scene.robot_kind.startswith("primitives")
    assert full.vu.show_visual is False
    assert lights[-1] == {"enabled": True, "cast_shadow": False}  # no shadows
    assert app.render_period() == 1.0 / LIGHT_SCENE_HZ > 1.0 / app.scene_hz
    u0 = scene.robot_updates
    scene.update(app.loop.snapshot())  # the light robot is the one that moves now
    assert scene.robot_updates == u0 + 1
    scene.set_light(False)
    assert scene.robot is full and scene.robot_kind == "urdf" and full.vu.show_visual is True
    assert lights[-1] == {"enabled": True, "cast_shadow": True}
    assert app.render_period() == 1.0 / app.scene_hz
