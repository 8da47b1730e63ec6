"""`scripted`: the harness's default backbone, a privileged expert that reads the simulator instead of cameras.

Each query it reads the BDDL goal and the object geometry from `obs.privileged`, picks the first goal atom that
does not hold yet, asks that atom's skill for a Cartesian target from the *current* state, and returns 8 actions
towards it (executed open loop, like OpenVLA-OFT's chunks). It has no randomness: the same simulator state and the
same per-episode phase memory give the same chunk, so it is a fair reference for paired stress and guard runs.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation, chunk_size_param
from harness.plugins.scripted.control import GRIPPER_OPEN, Target, chunk, yaw_of
from harness.plugins.scripted.goals import SUPPORTED, SUPPORTED_NOTES, Subgoal, parse_goal
from harness.plugins.scripted.order import current_goal, holds
from harness.plugins.scripted.scene import Scene
from harness.plugins.scripted.skills import Skill, skill_for
from harness.plugins.scripted.status import Status


HISTORY_KEPT = 16  # phases of the last skill kept in a record's backbone_report
REFERENCE_CHUNK = 8  # actions a query executed when the skills' phase timers were tuned


@dataclass(frozen=True)
class ScriptedParams:
    # The skills' phase timers were tuned at 8 actions a query and are kept in 8-step chunks: a query advances them
    # by chunk_size / 8, so a phase lasts as many steps at any chunk size (8 gives the actions it always gave).
    chunk_size: int = chunk_size_param(8, hi=32, help="actions per query, executed open loop (OFT: 8)")


class Scripted(Backbone):
    name = "scripted"
    version = "1.0"
    summary = "privileged scripted expert (reads object poses and the BDDL goal from the simulator; no cameras)"
    Params = ScriptedParams
    list_note = "goal predicates: " + ", ".join(SUPPORTED_NOTES)

    def __init__(self, params: Any = None) -> None:
        super().__init__(params if params is not None else ScriptedParams())
        self._skills: dict[Subgoal, Skill] = {}
        self._scene: Scene | None = None
        self._env_id: int | None = None
        self._goal: Subgoal | None = None
        self._done: list[Subgoal] = []
        self.last_status: Status | None = None
        # A labeller of another controller's states sets this (harness.plugins.sample.expert): its pick skills then
        # carry on from grasps they did not make. Never an option: the expert's own episodes keep their behaviour.
        self.adopt_grasps = False

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=self.params.chunk_size, cameras=(), privileged=True, proprio=False)

    @classmethod
    def reads(cls, params: Any) -> frozenset[str]:
        return frozenset({"sim"})  # object poses, the robot's state and the BDDL goal, from the simulator only

    def reset(self, instruction: str, context: EpisodeContext | None = None) -> None:
        self._skills = {}
        self._goal = None
        self._done = []
        self.last_status = None

    def snapshot(self) -> Any:
        """The skills' phase clocks and grasp memory, the goal and the goals done: what a plan depends on besides
        the simulator (the scene cache is rebuilt from the simulator)."""
        return copy.deepcopy((self._skills, self._goal, self._done, self.last_status))

    def restore(self, snapshot: Any) -> None:
        self._skills, self._goal, self._done, self.last_status = copy.deepcopy(snapshot)

    def _scene_for(self, env: Any) -> Scene:
        inner = env.env if hasattr(env, "env") else env
        # robosuite rebuilds its MjSim on a hard reset, so the cache is keyed on the sim, not the env.
        key = id(inner.sim)
        if self._scene is None or self._env_id != key or self._scene.sim is not inner.sim:
            self._scene = Scene(inner)
            self._env_id = key
        return self._scene

    def act(self, obs: Observation) -> np.ndarray:
        return self.plan(obs, self.params.chunk_size)

    def plan(self, obs: Observation, n: int) -> np.ndarray:
        """`n` actions from this state towards the current skill's target; the skill's clock advances as one query
        of `chunk_size` actions (a labeller re-planning at every step asks for a longer chunk at chunk size 1)."""
        view = obs.privileged
        if view is None:
            raise RuntimeError("scripted: needs privileged simulator access (obs.privileged is None)")
        goals = parse_goal(view.goal_state, SUPPORTED)
        if view.env is None:
            raise RuntimeError("scripted: the privileged view carries no simulator env")
        scene = self._scene_for(view.env)
        goal = current_goal(scene, goals)
        self._goal = goal
        self._done = [g for g in goals if holds(scene, g)]
        if goal is None:  # everything holds (the env ends the episode on success; this is a transient)
            target = Target(scene.eef_pos(), yaw_of(scene.eef_mat()), GRIPPER_OPEN)
            self.last_status = Status("done")
        else:
            skill = self._skills.get(goal)
            if skill is None:
                skill = self._skills[goal] = skill_for(goal, scene, goals, pace=self.params.chunk_size / REFERENCE_CHUNK,
                                                       adopt_grasps=self.adopt_grasps)
            target, self.last_status = skill.target(scene)
        return chunk(
            scene.eef_pos(), scene.eef_vel(), scene.eef_mat(), scene.eef_angvel(), target, n
        )

    def episode_report(self) -> dict[str, Any] | None:
        """Where the expert stood when the episode ended, so a failure without an error still says why: the goal
        atom it was working on, the phase its skill was in (`gave-up` after too many failed grasps; `lift` or `pull`
        when the step budget ran out mid-move), the phases that skill went through, and the atoms that held."""
        if self.last_status is None:
            return None  # no query was made (an error before the first step)
        skill = self._skills.get(self._goal) if self._goal is not None else None
        return {
            "subgoal": None if self._goal is None else str(self._goal),
            "phase": self.last_status.phase,
            "note": self.last_status.note,
            "phases": list(getattr(skill, "history", []))[-HISTORY_KEPT:],
            "held": [str(g) for g in self._done],
        }

    def describe(self) -> dict[str, Any]:
        return {
            "privileged": True,
            "reads": "object poses, collision geometry, joint positions, contacts, BDDL goal",
            "predicates": list(SUPPORTED),
        }
