"""Closing a hinged door (the microwave's): push its free end round the hinge with the closed hand.

The door is the body its hinge moves; its slab is that body's largest collision geom. The hand comes down beside
the slab, on the side away from where the door swings, three quarters of the way out from the hinge, with the
palm's long side along the door, and then follows the arc the pushed point takes, a few tenths of a radian ahead of
it, until the predicate holds. Opening a closed door needs its handle pulled round the same arc, which this skill
does not do: it raises `NotImplementedError` naming the predicate (an error record, not a flailing episode).

approach -> descend -> push -> retreat
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.plugins.scripted import articulation as art
from harness.plugins.scripted.control import GRIPPER_CLOSE, GRIPPER_OPEN, Target, yaw_for_finger_axis, yaw_of
from harness.plugins.scripted.clock import PhaseState
from harness.plugins.scripted.goals import Subgoal
from harness.plugins.scripted.reach import approach, descend
from harness.plugins.scripted.scene import Scene
from harness.plugins.scripted.status import Status

PREGRASP = 0.08
RADIUS = 0.75  # push this far out along the door (fraction of its length from the hinge)
STANDOFF = 0.02  # grip site off the slab's face before pushing
LEAD = 0.25  # radians the push target runs ahead of the door
OVERSHOOT = 0.1  # radians past the goal: the door stops at its limit anyway
PUSH_CHUNKS = 12


@dataclass(frozen=True)
class Slab:
    hinge: np.ndarray  # xy of the hinge axis
    radius: float  # horizontal distance from the hinge to the free end
    angle: float  # heading of the door, hinge -> free end
    half_thick: float
    z: float  # height of the slab's middle


def slab(scene: Scene, j: art.Joint) -> Slab:
    geoms = art.body_geoms(scene, j.body)
    sizes = {g: float(np.prod(scene.model.geom_size[g][:3] + 1e-4)) for g in geoms if int(scene.model.geom_type[g]) == 6}
    if not sizes:
        raise NotImplementedError(f"scripted: door of {j.fixture!r} has no box slab to push")
    g = max(sizes, key=sizes.__getitem__)
    corners = art.geom_corners(scene, g)
    hinge = art.anchor(scene, j)[:2]
    d = corners[:, :2] - hinge
    far = d[int(np.argmax(np.linalg.norm(d, axis=1)))]
    centre = corners.mean(axis=0)
    return Slab(hinge, float(np.linalg.norm(far)), math.atan2(far[1], far[0]), float(min(scene.model.geom_size[g][:3])), float(centre[2]))


@dataclass
class Door(PhaseState):
    goal: Subgoal

    def __post_init__(self) -> None:
        if self.goal.predicate != "close":
            raise NotImplementedError(
                f"scripted: predicate {self.goal.predicate!r} not supported on a hinged door ({self.goal.obj}); "
                "only 'close' is"
            )

    def target(self, scene: Scene) -> tuple[Target, Status]:
        j = art.joint(scene, self.goal.obj)
        aim, _ = art.goal_qpos(scene, j, self.goal.predicate)
        q = art.qpos(scene, j)
        s = slab(scene, j)
        eef = scene.eef_pos()
        self.clock.tick()
        # A point of the door moves, per unit qpos, along axis x (point - hinge): turn = +1 counter-clockwise.
        turn = float(np.sign(art.axis(scene, j)[2]) * np.sign(aim - q))
        r = RADIUS * s.radius

        def point(angle: float, off: float) -> np.ndarray:
            u = np.array([math.cos(angle), math.sin(angle)])
            t = turn * np.array([-u[1], u[0]])  # which way the point moves
            return np.r_[s.hinge + u * r - t * off, s.z]

        yaw = yaw_for_finger_axis(s.angle, yaw_of(scene.eef_mat()))
        start = point(s.angle, s.half_thick + STANDOFF)
        note = f"q={q:.3f} aim={aim:.3f}"
        if self.phase == "approach":
            t = approach(scene, start + np.array([0.0, 0.0, PREGRASP]), yaw, exclude=(j.fixture,), gripper=GRIPPER_CLOSE)
            if t is not None:
                return t, Status("approach", note)
            self._set("descend")
        if self.phase == "descend":
            t = descend(scene, start, yaw, gripper=GRIPPER_CLOSE)
            if t is not None and self.clock.time < 8:
                return t, Status("descend", note)
            self._set("push")
        if self.phase == "push":
            if self.clock.time < PUSH_CHUNKS + 1:
                ahead = min(abs(aim - q) + OVERSHOOT, LEAD)
                goal = point(s.angle + turn * ahead, 0.0)
                return Target(goal, yaw, GRIPPER_CLOSE, vmax=0.008), Status("push", note)
            self._set("retreat")
        if self.phase == "retreat":
            if self.clock.time < 3:
                return Target(eef + np.array([0.0, 0.0, 0.06]), yaw_of(scene.eef_mat()), GRIPPER_OPEN), Status("retreat", note)
            self._set("approach")
            return self.target(scene)
        return Target(eef, yaw_of(scene.eef_mat()), GRIPPER_OPEN), Status(self.phase, "idle")
