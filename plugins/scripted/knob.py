"""Turning a stove knob (`turnon` / `turnoff`): grip the knob's ridge from above and twist the wrist.

LIBERO's stove knob is a hinge about the vertical axis whose tallest collision geom is a ridge across its top. The
hand comes down on the axis with the fingers across the ridge's narrow side, closes, and turns its yaw by the qpos
still missing (a turn of the hand about the grip site is a turn of the knob about its axis), then lets go and rises.
It stops as soon as the predicate holds (the backbone moves on); a twist that slipped starts over from above.

approach -> descend -> close -> twist -> release -> retreat
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.plugins.scripted import articulation as art
from harness.plugins.scripted.control import GRIPPER_CLOSE, GRIPPER_OPEN, Target, yaw_for_finger_axis, yaw_of
from harness.plugins.scripted.clock import PhaseState
from harness.plugins.scripted.goals import Subgoal
from harness.plugins.scripted.grasp import ANGLES, horizontal_widths
from harness.plugins.scripted.reach import approach, descend
from harness.plugins.scripted.scene import Scene
from harness.plugins.scripted.status import Status

PREGRASP = 0.06
BELOW_TOP = 0.015  # grip site below the ridge's top (the fingertips reach 1 cm lower still)
MAX_TWIST = 0.6  # radians of yaw asked for per query
TWIST_CHUNKS = 6  # a twist that has not got there by then has slipped


@dataclass
class Knob(PhaseState):
    goal: Subgoal
    yaw: float = 0.0

    def _grip(self, scene: Scene, j: art.Joint) -> tuple[np.ndarray, float]:
        """Grip-site position on the knob's axis and the yaw that puts the fingers across its ridge."""
        geoms = art.body_geoms(scene, j.body)
        corners = [art.geom_corners(scene, g) for g in geoms]
        ridge = max(corners, key=lambda c: float(c[:, 2].max()))
        widths, _ = horizontal_widths(ridge)
        narrow = float(ANGLES[int(np.argmin(widths))])
        axis_xy = art.anchor(scene, j)[:2]
        top = float(ridge[:, 2].max())
        return np.r_[axis_xy, top - BELOW_TOP], yaw_for_finger_axis(narrow, yaw_of(scene.eef_mat()))

    def target(self, scene: Scene) -> tuple[Target, Status]:
        j = art.joint(scene, self.goal.obj)
        aim, _ = art.goal_qpos(scene, j, self.goal.predicate)
        q = art.qpos(scene, j)
        eef = scene.eef_pos()
        yaw_now = yaw_of(scene.eef_mat())
        self.clock.tick()
        note = f"q={q:.3f} aim={aim:.3f}"

        if self.phase == "approach":
            pos, self.yaw = self._grip(scene, j)
            t = approach(scene, pos + np.array([0.0, 0.0, PREGRASP]), self.yaw, exclude=(j.fixture,))
            if t is not None:
                return t, Status("approach", note)
            self._set("descend")
        if self.phase == "descend":
            pos, _ = self._grip(scene, j)
            t = descend(scene, pos, self.yaw)
            if t is not None and self.clock.time < 8:
                return t, Status("descend", note)
            self._set("close")
        if self.phase == "close":
            if self.clock.time < 3:
                return Target(eef, self.yaw, GRIPPER_CLOSE, vmax=0.004), Status("close", note)
            self._set("twist")
        if self.phase == "twist":
            if self.clock.time < TWIST_CHUNKS + 1:
                turn = float(np.clip(aim - q, -MAX_TWIST, MAX_TWIST))
                pos, _ = self._grip(scene, j)
                return Target(np.r_[pos[:2], eef[2]], yaw_now + turn, GRIPPER_CLOSE, vmax=0.004), Status("twist", note)
            self._set("release")
        if self.phase == "release":
            if self.clock.time < 2:
                return Target(eef, yaw_now, GRIPPER_OPEN, vmax=0.002), Status("release", note)
            self._set("retreat")
        if self.phase == "retreat":
            if self.clock.time < 3:
                return Target(eef + np.array([0.0, 0.0, 0.05]), yaw_now, GRIPPER_OPEN), Status("retreat", note)
            self._set("approach")
            return self.target(scene)
        return Target(eef, yaw_now, GRIPPER_OPEN), Status(self.phase, "idle")


__all__ = ["Knob"]
