"""`--executor ray`: the run's episodes on a Ray cluster, with the records and resume semantics of the local pool.

Ray is the engine: it starts the worker processes (actors) on the cluster's nodes, ships each episode to one and its
record back. Each actor holds one `EpisodeRunner` (backbone loaded once, one warm env), exactly as a local worker
does, so a record does not depend on where its episode ran. The driver hands each actor a *task unit*
(`harness.runner.work_units`: the episodes of one task, arms of a pair together) and feeds it the unit's episodes
one at a time, so records stream to `records.jsonl` as episodes finish and a resumed run skips what is there.

Failures are data, as in the local pool: an actor that dies (segfault, OOM kill, lost node) yields a
`WorkerCrashed` record and a retry on a fresh actor; an episode over `--episode-timeout` kills its actor and is
recorded as `EpisodeTimeout`.

Without `--address` a private Ray instance is started on this machine: `--workers` CPUs, no dashboard, no metrics
export, usage statistics off, bound to 127.0.0.1. With `--address` (e.g. `ray://head:10001` or `auto`) the driver
joins that cluster and starts `--workers` actors there; `--save-trajectories` and `--video` files are then written
on the node that ran the episode (use a shared filesystem for the run directory).
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from harness.config import RunConfig
from harness.errors import UsageError
from harness.records import EpisodeRecord, record_from_json
from harness.runner import RETRYABLE_ERRORS, RunAborted, _error_record, work_units
from harness.worker import EpisodeSpec

# Environment the actors need whether or not they share this machine's environment (a remote cluster does not).
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "RCRM_HARNESS_GL_OK", "RCRM_HARNESS_PLUGINS", "RCRM_HARNESS_RESET",
                 "LP_NUM_THREADS")
QUIET_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_enable_metrics_collection": "0"}


class EpisodeActor:
    """One worker slot: an `EpisodeRunner` that keeps its backbone loaded and its env warm."""

    def __init__(self, config: RunConfig, run_id: str, run_dir: str, workers_here: int) -> None:
        from harness.render_threads import configure_render_threads
        from harness.worker import EpisodeRunner

        configure_render_threads(workers_here)
        self.runner = EpisodeRunner(config, run_id, run_dir)

    def ready(self) -> tuple[int, dict[str, Any], dict[str, Any]]:
        return os.getpid(), self.runner.backbone.describe(), dict(self.runner.spec.__dict__)

    def run(self, spec: EpisodeSpec) -> tuple[str, int]:
        self.runner.env_for(spec.task_id)
        record = self.runner.run(spec)
        return record.to_json(), self.runner.env_constructions


@dataclass
class _Slot:
    actor: Any
    unit: deque[EpisodeSpec] = field(default_factory=deque)
    current: EpisodeSpec | None = None
    started: float = 0.0
    constructions: int = 0


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError("--executor ray needs Ray: pip install 'rcrm-harness[ray]'") from None
    return ray


class RayExecutor:
    def __init__(self, config: RunConfig, run_id: str, run_dir: str) -> None:
        self.config = config
        self.run_id = run_id
        self.run_dir = run_dir
        self.backbone_description: dict[str, Any] | None = None
        self.env_constructions = 0
        self._ray = _ray()
        self._actor_cls: Any = None

    # -- cluster ---------------------------------------------------------------------------------------------------
    def _connect(self, slots: int) -> bool:
        """Join `--address` or start a private local instance; True when we started it (and must stop it)."""
        ray = self._ray
        for key, value in QUIET_ENV.items():
            os.environ.setdefault(key, value)
        env_vars = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
        runtime_env = {"env_vars": env_vars} if env_vars else None
        common = {"runtime_env": runtime_env, "log_to_driver": False, "configure_logging": False,
                  "ignore_reinit_error": False}
        address = self.config.address
        if address and address != "local":
            ray.init(address=address, **common)
            return False
        ray.init(
            num_cpus=slots,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            _system_config={"enable_metrics_collection": False},
            **common,
        )
        return True

    def _spawn(self, workers_here: int) -> _Slot:
        if self._actor_cls is None:
            self._actor_cls = self._ray.remote(num_cpus=1, max_restarts=0)(EpisodeActor)
        actor = self._actor_cls.remote(self.config, self.run_id, self.run_dir, workers_here)
        return _Slot(actor=actor)

    # -- the run ---------------------------------------------------------------------------------------------------
    def run(self, todo: list[EpisodeSpec], on_record: Callable[[EpisodeRecord], None]) -> None:
        if not todo:
            return
        ray = self._ray
        cfg = self.config
        max_attempts = 1 + max(cfg.retries, 0)
        n = max(cfg.workers, 1)
        units = deque(deque(u) for u in work_units(todo, n))
        n = min(n, len(units))
        started_here = self._connect(n)
        workers_here = n if started_here else 1  # render threads: split this machine's cores only when we fill it
        slots: list[_Slot] = []
        inflight: dict[Any, _Slot] = {}
        retry: deque[EpisodeSpec] = deque()

        def feed(slot: _Slot) -> None:
            if not slot.unit:
                if retry:
                    slot.unit.append(retry.popleft())
                elif units:
                    slot.unit = units.popleft()
            if slot.unit:
                slot.current = slot.unit.popleft()
                slot.started = time.monotonic()
                inflight[slot.actor.run.remote(slot.current)] = slot
            else:
                slot.current = None

        def lost(slot: _Slot, kind: str, message: str) -> None:
            spec = slot.current
            leftover = list(slot.unit)
            ray.kill(slot.actor, no_restart=True)
            slots.remove(slot)
            if spec is not None:
                on_record(_error_record(cfg, self.run_id, spec, kind, message))
                if kind in RETRYABLE_ERRORS and spec.attempt < max_attempts:
                    retry.append(EpisodeSpec(spec.index, spec.task_id, spec.init_index, spec.arm, spec.stress_id,
                                             spec.attempt + 1))
            if leftover:
                units.appendleft(deque(leftover))
            if retry or units:
                fresh = self._spawn(workers_here)
                slots.append(fresh)
                self._check_ready([fresh])
                feed(fresh)

        try:
            slots.extend(self._spawn(workers_here) for _ in range(n))
            self._check_ready(slots)
            for slot in list(slots):
                feed(slot)
            while inflight:
                done, _ = ray.wait(list(inflight), num_returns=1, timeout=0.5)
                for ref in done:
                    slot = inflight.pop(ref)
                    try:
                        record_json, constructions = ray.get(ref)
                    except (ray.exceptions.RayActorError, ray.exceptions.ObjectLostError) as exc:
                        lost(slot, "WorkerCrashed", f"Ray actor died during the episode: {type(exc).__name__}: "
                                                    f"{str(exc).splitlines()[0] if str(exc) else ''}")
                        continue
                    except ray.exceptions.RayTaskError as exc:  # EpisodeRunner.run does not raise; this is a bug
                        lost(slot, "WorkerCrashed", f"the episode raised outside the episode loop: {exc}")
                        continue
                    self.env_constructions += constructions - slot.constructions
                    slot.constructions = constructions
                    slot.current = None
                    on_record(record_from_json(record_json))
                    feed(slot)
                if cfg.episode_timeout:
                    now = time.monotonic()
                    for ref, slot in list(inflight.items()):
                        if now - slot.started > cfg.episode_timeout:
                            del inflight[ref]
                            lost(slot, "EpisodeTimeout",
                                 f"episode exceeded --episode-timeout {cfg.episode_timeout:g} s; its actor was killed")
        finally:
            for slot in slots:
                try:
                    ray.kill(slot.actor, no_restart=True)
                except Exception:  # noqa: BLE001 - already gone
                    pass
            ray.shutdown()

    def _check_ready(self, slots: list[_Slot]) -> None:
        ray = self._ray
        try:
            answers = ray.get([s.actor.ready.remote() for s in slots])
        except ray.exceptions.RayError as exc:
            raise RunAborted(f"a Ray actor could not start: {exc}") from None
        if self.backbone_description is None and answers:
            _pid, describe, spec = answers[0]
            self.backbone_description = {"describe": describe, "spec": spec}
