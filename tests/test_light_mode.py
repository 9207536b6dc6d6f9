"""Light render mode on the console side (issue 14 §6): the URDF robot swapped for primitives (and their
joint updates), shadows off (what the page is told), a lower scene rate; and back."""

from __future__ import annotations

from conftest import LAB, wait_until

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
    # the light robot is the one the render thread moves now (set_light and update share the scene's lock:
    # no frame that began before the swap moves the URDF after it)
    moved = {"light": 0, "full": 0}

    def counted(which, robot):
        real_set = robot.set_joints

        def set_joints(*a):
            moved[which] += 1
            return real_set(*a)

        monkeypatch.setattr(robot, "set_joints", set_joints)

    counted("light", scene.robot)
    counted("full", full)
    wait_until(lambda: moved["light"] >= 2, "the render thread to move the light robot")
    assert moved["full"] == 0
    scene.set_light(False)
    assert scene.robot is full and scene.robot_kind == "urdf" and full.vu.show_visual is True
    assert lights[-1] == {"enabled": True, "cast_shadow": True}
    assert app.render_period() == 1.0 / app.scene_hz
