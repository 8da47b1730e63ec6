"""The pick-and-place skill: a small phase machine re-planned from the simulator state at every query.

approach -> descend -> close -> lift -> carry -> lower -> release -> retreat

Each query first checks the phase against the real state (a grasp that slipped sends the hand back to `approach`,
an object knocked elsewhere is re-planned), then emits one chunk towards the phase's target. The only memory is
the phase, how long it has lasted (in 8-step chunks), and the number of grasp attempts; all of it lives on this object, which
the backbone rebuilds at every `reset`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harness.plugins.scripted.control import GRIPPER_CLOSE, GRIPPER_OPEN, Target, wrap, yaw_of
from harness.plugins.scripted.clock import PhaseState
from harness.plugins.scripted.goals import Subgoal
from harness.plugins.scripted.grasp import Grasp, extraction_shift, plan_grasp, transit_height
from harness.plugins.scripted.reach import approach
from harness.plugins.scripted.scene import Scene
from harness.plugins.scripted.spot import free_spot
from harness.plugins.scripted.status import Status

PREGRASP = 0.06  # height of the pre-grasp pose above the grasp
CLEAR = 0.035  # clearance kept between a carried object (or the fingertips) and what it passes over
RELEASE_GAP = 0.012  # object bottom above the support when the gripper opens
CLOSE_CHUNKS = 2  # 16 steps: the Panda fingers need ~10 steps to close
RELEASE_CHUNKS = 1
MAX_ATTEMPTS = 4
HELD_ACCEL = 0.003  # m/step^2 while carrying: a jerk can shake a rim-pinched bowl loose


@dataclass
class PickPlace(PhaseState):
    goal: Subgoal
    sharing: tuple[str, ...] = ()  # other objects the goal puts on the same region
    attempts: int = 0
    stalls: int = 0
    extract: np.ndarray | None = None
    bias: np.ndarray = field(default_factory=lambda: np.zeros(2))
    grasp: Grasp | None = None
    hold_offset: np.ndarray | None = None
    spot: np.ndarray | None = None  # where in a shared region the object goes, chosen once
    # Carry on from a grasp this skill did not make (the expert labelling another controller's states). Off for the
    # expert's own episodes, whose records stay what they were: there a grasp it did not command is a stressor's
    # doing (a flipped gripper command closing on the object), which the skill has always handled its own way.
    adopt_grasps: bool = False

    # -- helpers ---------------------------------------------------------------------------------------------------
    def _set(self, phase: str) -> None:
        if phase != self.phase:  # re-entering the phase it is in keeps its time and bias
            super()._set(phase)
            self.bias = np.zeros(2)

    def _integrate(self, goal_xy: np.ndarray, eef: np.ndarray) -> np.ndarray:
        """Aim past a steady xy error: near its reach the arm sags sideways while it moves down, which a pure
        proportional chunk never removes. The offset builds up over time within one phase (0.6 of the error per
        8 steps, scaled by `pace`, so a shorter chunk integrates no faster) and is capped."""
        self.bias = np.clip(self.bias + 0.6 * self.clock.pace * (goal_xy - eef[:2]), -0.02, 0.02)
        return goal_xy + self.bias

    def _destination(self, scene: Scene) -> tuple[np.ndarray, float]:
        """Centre (xy) of where the object goes, and the height of the surface it will rest on or drop past."""
        name = self.goal.target
        assert name is not None
        if scene.has_object(name):
            box = scene.box(name)
            xy = scene.body_pos(name)[:2]
            return xy, float(box.hi[2])
        region = scene.region(name)
        xy = region.pos[:2]
        parent = scene.region_parent(name)
        if self.goal.predicate == "in" and parent is not None:
            return xy, float(scene.box(parent).hi[2])  # drop in over the container's rim
        half_z = 0.0 if region.half is None else float(region.half[2])
        if self.goal.predicate == "on":
            if self.spot is None:
                self.spot = free_spot(scene, self.goal.obj, name, self.sharing)
            xy = self.spot
        return xy, float(region.pos[2] + half_z)

    def _held(self, scene: Scene) -> bool:
        obj = self.goal.obj
        if scene.grasping(obj):
            return True
        # MuJoCo's contacts on a pinched rim flicker (both finger contacts can vanish for a step while the object
        # still moves with the hand): an object that kept its offset to a not-fully-closed hand is still held.
        if self.hold_offset is not None and scene.gripper_width() > 0.003:
            offset = scene.eef_pos() - scene.body_pos(obj)
            return bool(np.linalg.norm(offset - self.hold_offset) < 0.02)
        return False

    def _stalled(self, scene: Scene) -> bool:
        return float(np.linalg.norm(scene.eef_vel())) < 0.0005

    # -- one query -------------------------------------------------------------------------------------------------
    def target(self, scene: Scene) -> tuple[Target, Status]:
        obj = self.goal.obj
        eef = scene.eef_pos()
        yaw_now = yaw_of(scene.eef_mat())
        self.clock.tick()

        if self.phase in ("extract", "lift", "carry", "lower") and not self._held(scene):
            self.attempts += 1
            self.hold_offset = None
            self._set("regrasp")
        if self.adopt_grasps and self.phase in ("approach", "descend") and scene.grasping(obj):
            # Both fingers already on the object although this skill never closed them: another controller (a
            # policy this expert labels from the states it reaches) made the grasp. Carry on from it rather than
            # open the hand to grasp again. Straight to lift: the extraction slide starts from a grasp this skill
            # planned, which there is none of.
            self.hold_offset = eef - scene.body_pos(obj)
            self._set("lift")
        if self.phase == "regrasp":
            # Open where we are, then lift clear before approaching again.
            if self.clock.time < 2:
                return Target(eef + np.array([0, 0, 0.03]), yaw_now, GRIPPER_OPEN), Status("regrasp", "opening")
            self._set("approach")

        if self.phase == "backup":
            self._set("approach")

        if self.phase == "approach":
            if self.attempts >= MAX_ATTEMPTS:
                return Target(eef, yaw_now, GRIPPER_OPEN), Status("gave-up")
            self.grasp = g = plan_grasp(scene, obj, self.grasp, place_xy=self._destination(scene)[0])
            pre = g.pos + np.array([0.0, 0.0, PREGRASP])
            t = approach(scene, pre, g.yaw, exclude=(obj,), clear=(CLEAR, 0.05))
            if t is None:
                self._set("descend")
            else:
                xy_err = float(np.linalg.norm(pre[:2] - eef[:2]))
                return t, Status("approach", f"xy_err={xy_err:.3f} yaw_err={abs(wrap(g.yaw - yaw_now)):.2f}")

        if self.phase == "descend":
            g = self.grasp
            assert g is not None
            fresh = plan_grasp(scene, obj, g, place_xy=self._destination(scene)[0])
            if np.linalg.norm(fresh.pos[:2] - g.pos[:2]) > 0.02:
                self._set("approach")  # the object moved under us
                return self.target(scene)
            err = g.pos - eef
            xy_off = float(np.linalg.norm(err[:2]))
            settled = self.clock.time >= 4 and self._stalled(scene) and float(np.linalg.norm(err)) < 0.02
            if float(np.linalg.norm(err)) < 0.008 or (abs(err[2]) < 0.012 and xy_off < 0.008 and self.clock.time >= 4) or settled:
                # (settled: held up a centimetre short by the object's own shape, a moka pot's lid; close there)
                self._set("close")
            elif self.clock.time >= 2 and self._stalled(scene) and (err[2] < -0.015 or xy_off > 0.01):
                # Stuck on something on the way down (a rim, a wall): back up and come down again, and after
                # two such stalls count it as a failed attempt so the plan may change.
                self.stalls += 1
                if self.stalls % 2 == 0:
                    self.attempts += 1
                self._set("backup")
                return Target(g.pos + np.array([0.0, 0.0, PREGRASP]), g.yaw, GRIPPER_OPEN), Status("backup")
            else:
                # Hold height while far off in xy so the fingers come down where they were meant to.
                goal = g.pos if xy_off < 0.008 else np.array([g.pos[0], g.pos[1], max(g.pos[2], eef[2] - 0.01)])
                goal = np.r_[self._integrate(g.pos[:2], eef), goal[2]]
                return Target(goal, g.yaw, GRIPPER_OPEN, vmax=0.008), Status("descend", f"err={np.linalg.norm(err):.3f}")

        if self.phase == "close":
            g = self.grasp
            assert g is not None
            # Lift as soon as both fingers bite (the close command stays on while lifting), else keep closing.
            if self.clock.time < CLOSE_CHUNKS and not (self.clock.time >= 1 and scene.grasping(obj)):
                return Target(g.pos, g.yaw, GRIPPER_CLOSE, vmax=0.004), Status("close")
            self.hold_offset = eef - scene.body_pos(obj)
            if not scene.grasping(obj):
                self.attempts += 1
                self.hold_offset = None
                self._set("regrasp")
                return self.target(scene)
            self.extract = extraction_shift(scene, obj)
            self._set("extract" if float(np.linalg.norm(self.extract)) > 0 else "lift")

        if self.phase == "extract":
            # Slide out from under whatever hangs over the object, barely lifted, before lifting it.
            g = self.grasp
            assert g is not None and self.extract is not None
            goal = g.pos + self.extract + np.array([0.0, 0.0, 0.006])
            if float(np.linalg.norm((goal - eef)[:2])) > 0.006 and self.clock.time < 4:
                return Target(goal, g.yaw, GRIPPER_CLOSE, vmax=0.006), Status("extract", f"shift={np.round(self.extract, 3)}")
            self._set("lift")

        dest_xy, support = self._destination(scene)
        obj_box = scene.box(obj)
        below = float(eef[2] - obj_box.lo[2])  # grip site above the object's bottom
        offset_xy = (eef - scene.body_pos(obj))[:2]
        place_xy = dest_xy + offset_xy
        yaw = self.grasp.yaw if self.grasp is not None else yaw_now
        over = transit_height(scene, eef, np.r_[place_xy, eef[2]], exclude=(obj,), radius=0.5 * float(max(obj_box.size[:2])))
        carry_z = max(over, support) + CLEAR + below
        release_z = support + RELEASE_GAP + below

        if self.phase == "lift":
            if eef[2] > carry_z - 0.015:
                self._set("carry")
            else:
                goal = np.array([eef[0], eef[1], carry_z + 0.01])
                return Target(goal, yaw, GRIPPER_CLOSE, accel=HELD_ACCEL), Status("lift", f"dz={carry_z - eef[2]:.3f}")

        if self.phase == "carry":
            xy_err = float(np.linalg.norm(place_xy - eef[:2]))
            # Lowering keeps correcting xy; a hand that stopped short (the arm near its reach) lowers from there.
            if xy_err < 0.012 or (xy_err < 0.025 and self._stalled(scene)):
                self._set("lower")
            else:
                goal = np.array([place_xy[0], place_xy[1], max(carry_z, eef[2] if xy_err > 0.05 else carry_z)])
                gentle = self.grasp is not None and self.grasp.shallow
                target = Target(goal, yaw, GRIPPER_CLOSE, vmax=0.01 if gentle else 0.0125,
                                accel=0.002 if gentle else HELD_ACCEL)
                return target, Status("carry", f"xy_err={xy_err:.3f}")

        if self.phase == "lower":
            dz = eef[2] - release_z
            # Let go once the object sits on something near the release height, or the hand cannot go lower.
            resting = dz < 0.04 and (scene.touches_other_than_robot(obj) or (self.clock.time >= 2 and self._stalled(scene)))
            if dz < 0.008 or resting:
                self._set("release")
            else:
                goal = np.r_[self._integrate(place_xy, eef), release_z]
                return Target(goal, yaw, GRIPPER_CLOSE, vmax=0.012 if dz > 0.04 else 0.006), Status("lower", f"dz={dz:.3f}")

        if self.phase == "release":
            if self.clock.time < RELEASE_CHUNKS:
                return Target(eef, yaw, GRIPPER_OPEN, vmax=0.002), Status("release")
            self._set("retreat")

        if self.phase == "retreat":
            if self.clock.time < 2:
                return Target(eef + np.array([0, 0, 0.06]), yaw, GRIPPER_OPEN), Status("retreat")
            self.attempts += 1
            self.hold_offset = None
            self._set("approach")
            return self.target(scene)

        return Target(eef, yaw_now, GRIPPER_OPEN), Status(self.phase, "idle")
