"""Opening and closing a drawer (a slide joint): pull it out by its handle, push it shut by its front.

The drawer is the body its slide joint moves; its handle is that body's collision geom standing out farthest in the
direction the drawer opens. To open, the hand comes down on the handle with the fingers across it, closes, and pulls
along the slide by the distance still missing; to close, the closed hand comes down just outside the handle and
pushes along the slide. Both stop as soon as the predicate holds (the backbone then moves on); a pull that slipped
starts over from above.

open:  approach -> descend -> close -> pull -> release -> retreat
close: approach -> descend -> push -> retreat
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.plugins.scripted import articulation as art
from harness.plugins.scripted.control import GRIPPER_CLOSE, GRIPPER_OPEN, Target, sideways_orientation, yaw_of
from harness.plugins.scripted.clock import PhaseState
from harness.plugins.scripted.goals import Subgoal
from harness.plugins.scripted.reach import approach, descend
from harness.plugins.scripted.scene import Scene
from harness.plugins.scripted.status import Status

PREGRASP = 0.06
INSERT_FROM = 0.04  # the sideways hand starts this far in front of the handle
GRIP_OUTSIDE = 0.012  # grip site this far outside the handle's centre: the upper fingertip stays off the front
PITCH = 0.45  # the sideways hand tipped down: level, the arm cannot reach low enough (shoulder at its limit)
PUSH_STANDOFF = 0.04  # grip site this far outside the handle's front before pushing
OVERSHOOT = 0.02  # pull/push past the remaining distance: the arm lags its target
MOVE_CHUNKS = 12
PULL_LEAD = 0.025  # how far the pull target runs ahead of the handle
PULL_PRESS = 0.006  # aim the pull this far low: the pulled hand rides up and off the handle otherwise
CLOSE_CHUNKS = 3  # 24 steps: the fingers must have bitten on the handle before the pull starts
SLIPPED = 0.03  # the hand this far from where it holds the handle: it let go
PULL_SPEED = 0.005  # metres per step: the slide is damped, and a fast pull tears the handle out of the fingers
PUSH_SPEED = 0.006
PUSH_PITCH = 0.9  # the pushing hand tipped towards the drawer, so the palm stays clear of the drawer above


@dataclass(frozen=True)
class Handle:
    centre: np.ndarray
    front: float  # how far the handle reaches along `out` from its centre
    out: np.ndarray  # unit horizontal direction the drawer opens in


def handle(scene: Scene, j: art.Joint) -> Handle:
    _, sign = art.goal_qpos(scene, j, "open")
    out = art.axis(scene, j) * sign
    out = np.array([out[0], out[1], 0.0])
    out /= max(float(np.linalg.norm(out)), 1e-9)
    corners = [art.geom_corners(scene, g) for g in art.body_geoms(scene, j.body)]
    best = max(corners, key=lambda c: float((c @ out).max()))
    centre = best.mean(axis=0)
    return Handle(centre, float((best @ out).max() - centre @ out), out)


@dataclass
class Drawer(PhaseState):
    goal: Subgoal

    def _pose(self, scene: Scene, h: Handle) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
        """Where the grip site goes before moving the drawer, where it comes from, and the hand's orientation.

        To pull, the hand is held sideways, pointing at the drawer, fingers closing vertically on the handle: from
        above, the inner finger would not fit between the handle and the drawer front. To push, the closed hand
        comes down outside the handle tipped towards it, palm across the slide: upright, the palm would hit the
        drawer above before the pushed one is shut."""
        if self.goal.predicate == "open":
            rot = sideways_orientation(-h.out, PITCH)
            grip = h.centre + h.out * GRIP_OUTSIDE
            return grip, grip + h.out * INSERT_FROM, 0.0, rot
        pos = h.centre + h.out * (h.front + PUSH_STANDOFF)
        return pos, pos + np.array([0.0, 0.0, PREGRASP]), 0.0, sideways_orientation(-h.out, PUSH_PITCH, across=True)

    def target(self, scene: Scene) -> tuple[Target, Status]:
        j = art.joint(scene, self.goal.obj)
        aim, _ = art.goal_qpos(scene, j, self.goal.predicate)
        q = art.qpos(scene, j)
        h = handle(scene, j)
        eef = scene.eef_pos()
        yaw_now = yaw_of(scene.eef_mat())
        pulling = self.goal.predicate == "open"
        grip = GRIPPER_OPEN if pulling else GRIPPER_CLOSE
        self.clock.tick()
        note = f"q={q:.3f} aim={aim:.3f}"

        pos, pre, yaw, rot = self._pose(scene, h)
        if self.phase == "approach":
            t = approach(scene, pre, yaw, exclude=(j.fixture,), gripper=grip, rot=rot)
            if t is not None:
                return t, Status("approach", note)
            self._set("descend")
        if self.phase == "descend":
            t = descend(scene, pos, yaw, gripper=grip, rot=rot)
            if t is not None and self.clock.time < 8:
                return t, Status("descend", note)
            self._set("close" if pulling else "move")
        if self.phase == "close":
            if self.clock.time < CLOSE_CHUNKS + 1:
                return Target(pos, yaw, GRIPPER_CLOSE, vmax=0.004, rot=rot), Status("close", note)
            self._set("move")
        if self.phase == "move":
            # A pulling hand far from where it holds the handle let go of it; a pushing one only leans on it.
            off = float(np.linalg.norm(eef - pos))
            if self.clock.time < MOVE_CHUNKS + 1 and (off < SLIPPED or not pulling):
                # The drawer moves along the slide axis by dq per unit qpos; go the rest of the way and a bit more.
                towards = art.axis(scene, j) * np.sign(aim - q)
                start = pos if pulling else h.centre + h.out * h.front
                # A pull leads the handle by a little only: far ahead, the hand outruns the damped drawer and the
                # handle slides out of the fingers.
                goal = start + towards * min(abs(aim - q) + OVERSHOOT, PULL_LEAD if pulling else 1.0)
                if pulling:
                    goal[2] -= PULL_PRESS
                vmax = PULL_SPEED if pulling else PUSH_SPEED
                status = Status("pull" if pulling else "push", f"{note} off={off:.3f}")
                return Target(goal, yaw, GRIPPER_CLOSE, vmax=vmax, rot=rot), status
            self._set("release")
        if self.phase == "release":
            if self.clock.time < 2:
                return Target(eef, yaw, GRIPPER_OPEN, vmax=0.002, rot=rot), Status("release", note)
            self._set("retreat")
        if self.phase == "retreat":
            if self.clock.time < 3:
                back = np.r_[h.out[:2] * 0.05, 0.0] if pulling else np.array([0.0, 0.0, 0.05])
                return Target(eef + back, yaw, GRIPPER_OPEN, rot=rot), Status("retreat", note)
            self._set("approach")
            return self.target(scene)
        return Target(eef, yaw_now, GRIPPER_OPEN), Status(self.phase, "idle")

