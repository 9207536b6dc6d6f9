"""The Stretch drawn in the scene: from primitives (``PrimitiveRobot``, also light mode's) or from its URDF
(``UrdfRobot``, whose lift, arm and finger frames are moved directly through console.viser_adapter)."""

from __future__ import annotations

import importlib.resources
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
from viser import transforms as tf

from console import viser_adapter
from console.meshes import lighten_scene
from sim2d.robot.stretch import DEFAULT_LIMITS, StretchLimits

log = logging.getLogger("retask.console.scene")

STRETCH_URDF = "SE3/stretch_description_SE3_eoa_wrist_dw3_tool_sg3.urdf"


class PrimitiveRobot:
    """The Stretch from boxes and cylinders: base, mast, lift carriage, sideways arm, gripper."""

    def __init__(self, server: Any, root: str = "/robot", limits: StretchLimits = DEFAULT_LIMITS):
        s = server.scene
        self.root = root
        s.add_cylinder(
            f"{root}/base", radius=limits.base_radius, height=0.25, color=(70, 70, 80), position=(0, 0, 0.125)
        )
        s.add_box(f"{root}/front", color=(240, 200, 40), dimensions=(0.05, 0.12, 0.02), position=(0.15, 0, 0.26))
        s.add_box(f"{root}/mast", color=(40, 40, 40), dimensions=(0.07, 0.07, 1.3), position=(-0.06, -0.1, 0.9))
        self.carriage = s.add_box(
            f"{root}/carriage",
            color=(200, 200, 210),
            dimensions=(0.12, 0.12, 0.1),
            position=(-0.06, -0.1, 0.5),
        )
        self.arm = s.add_box(
            f"{root}/arm",
            color=(150, 150, 160),
            dimensions=(1.0, 1.0, 1.0),
            scale=(0.05, 0.1, 0.04),
            position=(-0.06, 0.05, 0.5),
        )
        self.gripper = s.add_box(
            f"{root}/gripper", color=(30, 30, 30), dimensions=(0.06, 0.05, 0.05), position=(-0.06, 0.1, 0.5)
        )
        self.finger_l = s.add_box(
            f"{root}/finger_l",
            color=(60, 60, 60),
            dimensions=(0.015, 0.06, 0.03),
            position=(-0.02, 0.13, 0.5),
        )
        self.finger_r = s.add_box(
            f"{root}/finger_r",
            color=(60, 60, 60),
            dimensions=(0.015, 0.06, 0.03),
            position=(-0.10, 0.13, 0.5),
        )

    def set_joints(self, d: float, z: float, beta: float) -> None:
        d = max(0.02, d)
        self.carriage.position = (-0.06, -0.1, z)
        # the arm points along local +y (heading + pi/2); its tip is at distance d from the base origin
        self.arm.scale = (0.05, d + 0.1, 0.04)
        self.arm.position = (-0.06, (d - 0.1) / 2, z)
        self.gripper.position = (-0.06, d - 0.02, z)
        half = 0.0075 + max(0.0, beta) / 200.0  # beta in cm: half the aperture in metres, plus the finger
        self.finger_l.position = (-0.06 + half, d + 0.02, z)
        self.finger_r.position = (-0.06 - half, d + 0.02, z)

    @property
    def yaw_offset(self) -> float:
        return 0.0


class UrdfRobot:
    """The Stretch SE3 from ``hello-robot-stretch-urdf`` through ViserUrdf.

    The URDF's arm extends along its base's -y; the model's arm points at heading + pi/2, so the URDF is
    yawed by pi. The model's reach d (0-1.1 m from the base origin) is idealised; the URDF's telescope
    covers d0 .. d0 + 0.52 m, so the drawn arm saturates outside that and a small sphere marks the model's
    true tip.
    """

    ARM_JOINTS = ("joint_arm_l0", "joint_arm_l1", "joint_arm_l2", "joint_arm_l3")
    FINGERS = ("joint_gripper_finger_left", "joint_gripper_finger_right")

    def __init__(self, server: Any, root: str = "/robot", limits: StretchLimits = DEFAULT_LIMITS):
        # Why here: yourdfpy and trimesh cost ~0.5 s of start-up, paid only when the URDF is drawn
        import yourdfpy
        from viser.extras import ViserUrdf

        viser_adapter.check(urdf=True)  # ViserMismatch naming what is missing: the console refuses to start
        pkg = Path(str(importlib.resources.files("stretch_urdf")))
        path = pkg / STRETCH_URDF
        urdf = yourdfpy.URDF.load(
            str(path),
            mesh_dir=str(path.parent / "meshes"),
            build_collision_scene_graph=False,
            load_collision_meshes=False,
        )
        self.root = root
        self.beta_max = limits.beta_max
        self.names = list(urdf.actuated_joint_names)
        cfg = np.zeros(len(self.names))
        urdf.update_cfg(cfg)
        grasp = urdf.get_transform("link_grasp_center", "base_link")[:3, 3]
        self.d0 = float(-grasp[1])  # tip distance at zero extension (arm along -y)
        self.z0 = float(grasp[2])
        self.stroke = sum(float(urdf.joint_map[j].limit.upper) for j in self.ARM_JOINTS)
        self.lift_max = float(urdf.joint_map["joint_lift"].limit.upper)
        self.cfg = cfg
        # Why: the full meshes are 9.3 MB that every client is sent and a stalled one holds (issue 10 §2)
        self.faces_full, self.faces_drawn = lighten_scene(urdf.scene)
        self.vu = ViserUrdf(server, urdf, root_node_name=f"{root}/urdf")
        self.vu.update_cfg(cfg)
        self._fast = self._setup_fast_path()

    def _setup_fast_path(self) -> dict | None:
        """Map the joints we animate to ViserUrdf's frame handles, or None (then ``update_cfg``: this URDF
        lacks one of them).

        Why private fields: viser (1.1) has no public handle of a joint's frame and no way to look a scene
        node up by name, and ``update_cfg`` recomputes every joint of the Stretch (10-14 ms at each robot
        update on the render thread); console.viser_adapter reads them (ViserMismatch when they are gone)."""
        out = {}
        for jnt, fr in viser_adapter.urdf_joint_frames(self.vu):
            if jnt.name in ("joint_lift", *self.ARM_JOINTS, *self.FINGERS):
                origin = np.asarray(jnt.origin if jnt.origin is not None else np.eye(4), float)
                axis = np.asarray(jnt.axis if jnt.axis is not None else (1, 0, 0), float)
                out[jnt.name] = (fr, jnt.type, origin, axis / (np.linalg.norm(axis) or 1.0))
        if "joint_lift" not in out or any(j not in out for j in self.ARM_JOINTS):
            log.info("the Stretch URDF lacks the lift or an arm joint; using update_cfg for its joints")
            return None
        return out

    @property
    def yaw_offset(self) -> float:
        return math.pi

    def set_joints(self, d: float, z: float, beta: float) -> None:
        ext = min(max(d - self.d0, 0.0), self.stroke)
        lift = min(max(z - self.z0, 0.0), self.lift_max)
        finger = 0.35 * (min(max(beta, 0.0), self.beta_max) / self.beta_max) - 0.1  # radians, a visual cue only
        q = {"joint_lift": lift, "joint_gripper_finger_left": finger, "joint_gripper_finger_right": finger}
        for j in self.ARM_JOINTS:
            q[j] = ext / len(self.ARM_JOINTS)
        if self._fast is None:
            for name, v in q.items():
                if name in self.names:
                    self.cfg[self.names.index(name)] = v
            self.vu.update_cfg(self.cfg)
            return
        for name, v in q.items():
            fr, typ, origin, axis = self._fast[name] if name in self._fast else (None, None, None, None)
            if fr is None:
                continue
            if typ == "prismatic":
                fr.position = origin[:3, 3] + origin[:3, :3] @ (axis * v)
            elif typ in ("revolute", "continuous"):
                c, s = math.cos(v / 2), math.sin(v / 2)
                rot = tf.SO3(np.array([c, *(s * axis)]))
                fr.wxyz = (tf.SO3.from_matrix(origin[:3, :3]) @ rot).wxyz
