"""What runs inside one worker: builds the extensions once, keeps one env per task warm, runs episodes.

The same `EpisodeRunner` serves the local process pool and remote executors, so an episode's record does not depend
on where it ran.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext
from harness.pipeline.config import Resolved, RunConfig, StressCondition, condition_reach, resolve
from harness.interfaces.env import TaskEnv
from harness.pipeline.episode import WAIT_STEPS, EpisodeOutcome, actions_digest, run_episode
from harness.layers.guard import GuardLayer
from harness.infra.init_source import OFFICIAL, FreshPlacement, init_key, init_token, placement
from harness.pipeline.plan import EpisodeSpec, pair_key
from harness.interfaces.policy import BackboneLayer, Layer
from harness.interfaces.reach import UNKNOWN
from harness.results.records import EpisodeRecord
from harness.pipeline.shared_model import make_backbone
from harness.interfaces.registry import build_registry
from harness.layers.stack import build_stack
from harness.demos.recorder import DEMO_CAMERAS, DemoRecorder, demo_path
from harness.infra.video import EpisodeVideo, video_path
from harness.interfaces.stressor import SimStressor, Stressor


class EpisodeRunner:
    """Holds a worker's backbone, guard, suite and env cache."""

    def __init__(self, config: RunConfig, run_id: str, run_dir: str | None, max_envs: int = 1) -> None:
        self.config = config
        self.run_id = run_id
        self.run_dir = Path(run_dir) if run_dir else None
        self.registry = build_registry(config.plugins)
        self.resolved: Resolved = resolve(config, self.registry)
        self.suite = self.resolved.suite_entry.cls()
        self.backbone = make_backbone(config, self.resolved.backbone_entry.cls, self.resolved.backbone_params)
        self.backbone.load()
        self.spec = self.backbone.spec()
        self.backbone_facts = type(self.backbone).suite_facts(self.resolved.backbone_params, self.suite.name)
        self.guard = None
        if self.resolved.guard_entry is not None:
            self.guard = self.resolved.guard_entry.cls(self.resolved.guard_params)
            self.guard.load(config.calibration)
        self.calibration_episodes = calibration_episodes(self.resolved)
        self.max_envs = max_envs
        self.envs: dict[int, TaskEnv] = {}
        self.env_constructions = 0
        self.conditions = {c.stress_id: c for c in config.conditions}
        self.reach = condition_reach(self.resolved)
        self.max_steps = config.max_steps if config.max_steps is not None else self.suite.max_steps

    # -- envs ------------------------------------------------------------------------------------------------------
    def env_for(self, task_id: int) -> TaskEnv:
        env = self.envs.get(task_id)
        if env is not None:
            return env
        while len(self.envs) >= self.max_envs:
            _, old = self.envs.popitem()
            old.close()
        env = self.suite.make_env(task_id)
        self.env_constructions += 1
        self.envs[task_id] = env
        return env

    def prepare(self, task_id: int) -> float:
        """Build the task's env ahead of its episode; the seconds it took (0 when warm). A failure is left to `run`,
        which makes it the episode's record."""
        if task_id in self.envs:
            return 0.0
        started = time.perf_counter()
        try:
            self.env_for(task_id)
        except Exception:  # noqa: BLE001 - recorded by `run`, which tries again
            pass
        return time.perf_counter() - started

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()

    # -- stacks ----------------------------------------------------------------------------------------------------
    def _stressors(self, condition: StressCondition) -> list[Stressor]:
        out = []
        for entry, severity, params in self.resolved.stress[condition.stress_id]:
            out.append(entry.cls(params, severity=severity, run_seed=self.config.seed))
        return out

    def _stack(self, arm: str, stressors: list[Stressor]) -> tuple[Layer, list[SimStressor]]:
        backbone_layer = BackboneLayer(self.backbone, keep_proposals=self.config.save_trajectories)
        guard = self.guard if arm == "guarded" else None
        assert arm != "guarded" or guard is not None
        layer, sims = build_stack(backbone_layer, stressors, guard)
        return layer, [s for s in sims if isinstance(s, SimStressor)]

    # -- episodes --------------------------------------------------------------------------------------------------
    def run(self, spec: EpisodeSpec) -> EpisodeRecord:
        cfg = self.config
        suite = self.suite
        task = suite.task(spec.task_id)
        context = EpisodeContext(
            suite=suite.name,
            task_id=spec.task_id,
            task_name=task.name,
            init_index=spec.init_index,
            seed=cfg.seed,
            arm=spec.arm,
            max_steps=self.max_steps,
            init_token="" if cfg.init_source == OFFICIAL else init_token(cfg.init_source, spec.init_index, cfg.init_seed),
        )
        condition = self.conditions[spec.stress_id]
        stressors = self._stressors(condition)
        policy, sims = self._stack(spec.arm, stressors)
        extra_cameras = tuple(
            c for s in stressors for c in getattr(s, "cameras", ()) if s.channel == "observation"
        )
        guard = self.guard if spec.arm == "guarded" else None
        if guard is not None:
            extra_cameras = tuple(dict.fromkeys(extra_cameras + tuple(guard.cameras)))
        video = self._video(spec, policy)
        demo = self._demo(spec)
        if demo is not None:
            extra_cameras = tuple(dict.fromkeys(extra_cameras + demo.cameras))
        started = time.perf_counter()
        try:
            env = self.env_for(spec.task_id)
            init_state = self.init_state(spec)
        except Exception as exc:  # noqa: BLE001 - an env that cannot be built is this episode's failure
            outcome = failed_outcome(type(exc).__name__, str(exc), "env", time.perf_counter() - started)
        else:
            outcome = run_episode(
                env,
                policy,
                context,
                init_state,
                task.instruction,
                self.spec,
                # A guard that declares privileged access gets the simulator view even over a backbone that reads
                # cameras only (the backbone layer still strips it from such a backbone's observations).
                privileged=bool(self.spec.privileged or (guard is not None and guard.privileged)),
                sim_stressors=sims,
                extra_cameras=extra_cameras,
                action_bounds=cfg.action_bounds,
                render=cfg.render,
                on_frame=video,
                on_step=demo,
            )
        if video is not None:
            video.close()
            if video.error:
                print(f"warning: video of {spec.stress_id} t{spec.task_id} i{spec.init_index} {spec.arm} not written: "
                      f"{video.error}", file=sys.stderr, flush=True)
        if demo is not None:
            demo.save(success=outcome.success, instruction=task.instruction,
                      meta={"task": spec.task_id, "init": spec.init_index, "stress": spec.stress_id, "arm": spec.arm})
        trajectory = self._save_trajectory(spec, outcome) if cfg.save_trajectories else None
        record = self.record(spec, task.name, task.instruction, outcome, trajectory)
        report = self._backbone_report()
        if report is not None:
            record = dataclasses.replace(record, backbone_report=report)
        if (video is not None or demo is not None) and cfg.render != "every-step":
            # A video renders both cameras at every step (the official loop): the record says so.
            record = dataclasses.replace(record, render="every-step")
        return record

    def _demo(self, spec: EpisodeSpec) -> DemoRecorder | None:
        if self.config.demo_frames is None or self.run_dir is None:
            return None
        return DemoRecorder(demo_path(self.run_dir, spec.stress_id, spec.task_id, spec.init_index, spec.arm),
                            self.config.demo_frames, DEMO_CAMERAS)

    def init_state(self, spec: EpisodeSpec) -> np.ndarray | FreshPlacement:
        cfg = self.config
        if cfg.init_source == OFFICIAL:
            return self.suite.init_states(spec.task_id)[spec.init_index]
        return placement(self.suite.name, spec.task_id, spec.init_index, cfg.init_seed or 0)
    def _backbone_report(self) -> dict[str, Any] | None:
        try:
            return self.backbone.episode_report()
        except Exception as exc:  # noqa: BLE001 - a report that fails must not cost the episode its record
            return {"report_error": f"{type(exc).__name__}: {exc}"}

    def _video(self, spec: EpisodeSpec, policy: Layer) -> EpisodeVideo | None:
        """The frame writer when this episode is among the first `--video N` of its (condition, arm), else None.

        "First" is plan order within the condition (tasks, then init states), so it does not depend on workers."""
        cfg = self.config
        if not cfg.video or self.run_dir is None:
            return None
        rank = cfg.tasks.index(spec.task_id) * len(cfg.inits) + cfg.inits.index(spec.init_index)
        if rank >= cfg.video:
            return None
        interventions = None
        if isinstance(policy, GuardLayer):
            interventions = lambda: policy.report().get("interventions", "?")  # noqa: E731
        path = video_path(self.run_dir, spec.stress_id, spec.task_id, spec.init_index, spec.arm)
        return EpisodeVideo(path, spec.arm, self.max_steps, interventions)

    def record(
        self, spec: EpisodeSpec, task_name: str, instruction: str, outcome: EpisodeOutcome, trajectory: str | None
    ) -> EpisodeRecord:
        guarded = spec.arm == "guarded" and self.guard is not None
        for entry in outcome.stress:  # whether each stressor could change what this backbone reads
            entry["reach"] = self.reach.get(spec.stress_id, {}).get("stressors", {}).get(entry.get("name"), UNKNOWN)
        return build_record(
            config=self.config,
            run_id=self.run_id,
            suite_name=self.suite.name,
            max_steps=self.max_steps,
            spec=spec,
            task_name=task_name,
            instruction=instruction,
            outcome=outcome,
            backbone_name=self.backbone.name,
            backbone_version=self.backbone.version,
            privileged=bool(self.spec.privileged or (guarded and self.guard.privileged)),
            guard=self.guard.record_label(self.guard.params) if guarded else None,
            trajectory=trajectory,
            calibration_overlap=self._calibration_overlap(spec),
            backbone_facts=self.backbone_facts,
        )

    def _calibration_overlap(self, spec: EpisodeSpec) -> bool:
        cfg = self.config
        return init_key(self.suite.name, spec.task_id, cfg.init_source, spec.init_index, cfg.init_seed) in \
            self.calibration_episodes

    def _save_trajectory(self, spec: EpisodeSpec, outcome: EpisodeOutcome) -> str | None:
        if self.run_dir is None:
            return None
        folder = self.run_dir / "trajectories"
        folder.mkdir(parents=True, exist_ok=True)
        name = f"{spec.stress_id.replace('#', '_').replace('+', '_')}_t{spec.task_id}_i{spec.init_index}_{spec.arm}.npz"
        proposals = outcome.proposals
        arrays: dict[str, Any] = {"executed": outcome.executed}
        if proposals:
            arrays["proposal_step"] = np.array([p[0] for p in proposals], dtype=np.int64)
            arrays["proposal_number"] = np.array([p[1] for p in proposals], dtype=np.int64)
            arrays["proposal_offsets"] = np.cumsum([0] + [len(p[2]) for p in proposals]).astype(np.int64)
            arrays["proposals"] = np.concatenate([p[2] for p in proposals], axis=0)
        tmp = folder / f".{name}.tmp.npz"
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, folder / name)
        return f"trajectories/{name}"


def calibration_episodes(resolved: Resolved) -> frozenset[str]:
    """The scenes (`harness.infra.init_source.init_key`) the run's guard calibration was fitted on, as its guard reads them
    from the file; empty without a guard, a calibration, or a guard that cannot tell."""
    if resolved.guard_entry is None or not resolved.config.calibration:
        return frozenset()
    return frozenset(resolved.guard_entry.cls.calibration_episodes(resolved.config.calibration))


def build_record(
    *,
    config: RunConfig,
    run_id: str,
    suite_name: str,
    max_steps: int,
    spec: EpisodeSpec,
    task_name: str,
    instruction: str,
    outcome: EpisodeOutcome,
    backbone_name: str,
    backbone_version: str,
    privileged: bool,
    guard: str | None,
    trajectory: str | None = None,
    calibration_overlap: bool = False,
    backbone_facts: dict[str, Any] | None = None,
) -> EpisodeRecord:
    """The one place an episode record is made, for finished episodes and for those a worker never reported."""
    return EpisodeRecord(
        run_id=run_id,
        suite=suite_name,
        task_id=spec.task_id,
        task_name=task_name,
        instruction=instruction if outcome.instruction_given is None else outcome.instruction_given,
        original_instruction=instruction,
        init_index=spec.init_index,
        seed=config.seed,
        arm=spec.arm,
        guard=guard,
        backbone=backbone_name,
        backbone_version=backbone_version,
        privileged=privileged,
        stress_id=spec.stress_id,
        success=bool(outcome.success and outcome.error is None),
        steps=outcome.steps,
        max_steps=max_steps,
        wait_steps=WAIT_STEPS,
        policy_queries=outcome.queries,
        backbone_queries=outcome.backbone_queries,
        wall_s=round(outcome.wall_s, 4),
        backbone_s=round(outcome.backbone_s, 4),
        error=outcome.error,
        pair_key=pair_key(suite_name, spec.task_id, spec.init_index, config.seed, spec.stress_id, config.init_source,
                          config.init_seed),
        init_source=config.init_source,
        init_seed=config.init_seed,
        calibration_overlap=calibration_overlap,
        backbone_facts=dict(backbone_facts or {}),
        actions_digest=outcome.actions_digest,
        out_of_bounds_actions=outcome.out_of_bounds_actions,
        channel_redraws=outcome.channel_redraws,
        attempt=spec.attempt,
        render=config.render,
        stress=outcome.stress,
        guard_report=outcome.guard,
        trajectory=trajectory,
    )


def failed_outcome(error_type: str, message: str, phase: str, wall: float) -> EpisodeOutcome:
    """The outcome of an episode that never ran its loop (no env, or a worker that died or hung)."""
    empty = np.zeros((0, 7))
    return EpisodeOutcome(
        success=False,
        steps=0,
        queries=0,
        backbone_queries=0,
        instruction_given=None,
        error={"type": error_type, "message": message[:2000], "phase": phase, "where": ""},
        executed=empty,
        actions_digest=actions_digest(empty),
        wall_s=wall,
        backbone_s=0.0,
        out_of_bounds_actions=0,
    )
