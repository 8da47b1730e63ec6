"""Sim-channel layout changes in the spirit of LIBERO-Plus: robot initial joints and object positions at reset.

Both edit MjData (qpos) after `set_init_state`, which the next episode's `set_init_state` overwrites in full, so
nothing needs restoring. Every draw is checked before it is kept: MuJoCo's contacts must show no new
interpenetration deeper than `max_penetration` involving what moved, and the task must not already be satisfied at
the start. A rejected draw is redrawn (up to `tries` times, deterministically); if none is valid the scene is left
as the init state made it and the record says `rejected`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.params import param
from harness.interfaces.stressor import severity_table
from harness.stress.sim_common import RecordingSimStressor, body_name, contact_depths, forward, new_penetration, object_id

FREE_JOINT = 0  # mujoco.mjtJoint.mjJNT_FREE


class _CheckedLayout(RecordingSimStressor):
    """Draw a qpos change, check it, redraw on failure; subclasses say what moves and how."""

    touches = frozenset({"sim"})  # the robot or the objects start elsewhere: the world itself changes

    def moved_roots(self, sim) -> set[int]:
        raise NotImplementedError

    def propose(self, sim, rng: np.random.Generator, qpos: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """The changed copy of `qpos` (the init state's) and a description of the change."""
        raise NotImplementedError

    def is_identity(self) -> bool:
        return False

    def apply(self, sim, rng):
        if self.is_identity():
            return
        model, data = sim.model, sim.data
        original = np.array(data.qpos, copy=True)
        forward(model, data)
        before = contact_depths(model, data)
        roots = self.moved_roots(sim)
        reasons = []
        for attempt in range(self.params.tries):
            qpos, what = self.propose(sim, rng, original)
            data.qpos[:] = qpos
            forward(model, data)
            bad = new_penetration(before, contact_depths(model, data), roots, self.params.max_penetration)
            if bad is not None:
                (a, b), depth = bad
                reasons.append(f"{body_name(model, a)}/{body_name(model, b)} {depth * 1000:.1f} mm")
                continue
            if sim.env._check_success():
                reasons.append("task already satisfied")
                continue
            self.applied.update(what)
            self.applied["attempts"] = attempt + 1
            if reasons:
                self.applied["rejected_draws"] = reasons
            self.note("applied")
            return
        data.qpos[:] = original
        forward(model, data)
        self.applied["rejected"] = reasons
        self.note("rejected")


@dataclass(frozen=True)
class JointOffsetParams:
    offset: float = param(0.05, lo=0.0, hi=0.5, help="each arm joint moves by a uniform draw in [-offset, offset] (rad)")
    tries: int = param(10, lo=1, hi=100, help="draws tried before giving up")
    max_penetration: float = param(0.001, lo=0.0, hi=0.05, help="new interpenetration tolerated (m)")


class JointOffset(_CheckedLayout):
    """Robot initial-joint offset: after the init state is set, each arm joint angle is offset by an independent
    uniform draw in [-`offset`, `offset`] rad (drawn per episode, the same in both arms). The arm then starts
    from a pose the demonstrations never began in; the controller's nullspace pulls it back slowly.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | offset (rad) | 0 | 0.02 | 0.05 | 0.1 | 0.15 | 0.2 |
    """

    name = "sim-joints"
    version = "1.0"
    summary = "robot initial-joint offset at reset (collision-checked)"
    Params = JointOffsetParams
    severities = severity_table(offset=(0.0, 0.02, 0.05, 0.1, 0.15, 0.2))

    def is_identity(self) -> bool:
        return self.params.offset == 0.0

    def _joints(self, sim) -> np.ndarray:
        return np.asarray(sim.env.robots[0]._ref_joint_pos_indexes, dtype=np.int64)

    def moved_roots(self, sim) -> set[int]:
        model = sim.model
        joints = self._joints(sim)
        # qpos address -> joint -> body -> root: the robot's root body.
        jids = [int(np.flatnonzero(model.jnt_qposadr == adr)[0]) for adr in joints]
        return {int(model.body_rootid[model.jnt_bodyid[j]]) for j in jids}

    def propose(self, sim, rng, qpos):
        qpos = np.array(qpos, copy=True)
        idx = self._joints(sim)
        delta = rng.uniform(-self.params.offset, self.params.offset, size=len(idx))
        qpos[idx] += delta
        return qpos, {"joint_offsets": delta}


@dataclass(frozen=True)
class ObjectShiftParams:
    shift: float = param(0.02, lo=0.0, hi=0.2, help="horizontal displacement of each object (m), random direction")
    objects: str = param("all", choices=("all", "interest"), help="every movable object, or the task's objects of interest")
    tries: int = param(20, lo=1, hi=100, help="draws tried before giving up")
    max_penetration: float = param(0.001, lo=0.0, hi=0.05, help="new interpenetration tolerated (m)")


class ObjectShift(_CheckedLayout):
    """Small object position shifts at reset: each chosen movable object (not the fixtures: cabinet, stove, ...)
    slides horizontally by exactly `shift` metres in its own random direction (drawn per episode, the same in both
    arms); heights are kept, so resting contacts are unchanged. Rejected and redrawn when objects interpenetrate or
    the goal already holds.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | shift (m) | 0 | 0.005 | 0.01 | 0.02 | 0.03 | 0.05 |
    """

    name = "sim-objects"
    version = "1.0"
    summary = "small object position shifts at reset (collision- and goal-checked)"
    Params = ObjectShiftParams
    severities = severity_table(shift=(0.0, 0.005, 0.01, 0.02, 0.03, 0.05))

    def is_identity(self) -> bool:
        return self.params.shift == 0.0

    def targets(self, sim) -> list[tuple[str, int, int]]:
        """(object name, qpos address of its free joint, root body) of each object to move."""
        env, model = sim.env, sim.model
        names = list(env.objects_dict)
        if self.params.objects == "interest":
            interest = set(getattr(env, "obj_of_interest", []) or [])
            names = [n for n in names if n in interest]
        out = []
        for n in names:
            joints = env.objects_dict[n].joints
            if not joints:
                continue
            j = object_id(model, "joint", joints[0])
            if model.jnt_type[j] != FREE_JOINT:
                continue
            out.append((n, int(model.jnt_qposadr[j]), int(model.body_rootid[model.jnt_bodyid[j]])))
        return out

    def moved_roots(self, sim) -> set[int]:
        return {root for _, _, root in self.targets(sim)}

    def propose(self, sim, rng, qpos):
        qpos = np.array(qpos, copy=True)
        shifts = {}
        for name, adr, _ in self.targets(sim):
            angle = rng.uniform(0.0, 2.0 * np.pi)
            d = self.params.shift * np.array([np.cos(angle), np.sin(angle)])
            qpos[adr : adr + 2] += d
            shifts[name] = d
        return qpos, {"object_shifts": shifts}
