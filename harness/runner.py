"""Plans a run's episodes, runs them in worker processes, streams records to disk, resumes.

Order and determinism: the plan is (stress condition, task, init state, arm); records are appended as episodes
finish (fsynced), and when the run ends records.jsonl is rewritten atomically in plan order, so the final file is
the same for any number of workers and for a resumed run.

Isolation: every episode runs in a worker process. A worker that dies (segfault, OOM kill) is replaced; the episode
it was running gets an error record and is retried (`retries`, default once); an episode that exceeds
`episode_timeout` is ended by killing its worker and recorded as a timeout.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from harness.config import RunConfig
from harness.render_threads import configure_render_threads
from harness.records import EpisodeRecord, RecordWriter, read_records, record_from_json, write_records_atomic
from harness.init_source import init_key
from harness.worker import EpisodeRunner, EpisodeSpec, build_record, calibration_episodes, failed_outcome, guard_label

RETRYABLE_ERRORS = ("WorkerCrashed",)


def plan(config: RunConfig) -> list[EpisodeSpec]:
    """Every episode of the run, in its final order."""
    out: list[EpisodeSpec] = []
    for condition in config.conditions:
        for task_id in config.tasks:
            for init_index in config.inits:
                for arm in config.arms:
                    out.append(EpisodeSpec(len(out), task_id, init_index, arm, condition.stress_id))
    return out


def work_units(todo: list[EpisodeSpec], workers: int) -> list[list[EpisodeSpec]]:
    """Group episodes so each worker keeps one task's env warm; split tasks only when there are too few to share."""
    by_task: dict[int, list[EpisodeSpec]] = {}
    for spec in todo:
        by_task.setdefault(spec.task_id, []).append(spec)
    units: list[list[EpisodeSpec]] = []
    pieces = max(1, -(-2 * workers // max(len(by_task), 1))) if len(by_task) < 2 * workers else 1
    for specs in by_task.values():
        # Keep the arms of one (init, condition) together: they are compared with each other.
        groups: list[list[EpisodeSpec]] = []
        for spec in specs:
            if groups and (groups[-1][0].init_index, groups[-1][0].stress_id) == (spec.init_index, spec.stress_id):
                groups[-1].append(spec)
            else:
                groups.append([spec])
        n = min(pieces, len(groups))
        size = -(-len(groups) // n)
        for i in range(0, len(groups), size):
            units.append([s for g in groups[i : i + size] for s in g])
    # Longest first: fewer idle workers at the end.
    units.sort(key=len, reverse=True)
    return units


def is_final(record: EpisodeRecord, max_attempts: int) -> bool:
    """A record that settles its episode (a crashed attempt with retries left does not)."""
    if record.error is None:
        return True
    return record.error.get("type") not in RETRYABLE_ERRORS or record.attempt >= max_attempts


def final_records(records: Iterable[EpisodeRecord]) -> list[EpisodeRecord]:
    """The last attempt of every episode: what statistics count."""
    last: dict[tuple, EpisodeRecord] = {}
    for r in records:
        k = r.episode_key
        if k not in last or r.attempt >= last[k].attempt:
            last[k] = r
    return list(last.values())


# ---------------------------------------------------------------------------------------------------------------
# Worker process


def _worker_main(config: RunConfig, run_id: str, run_dir: str, conn: Connection, workers: int = 1) -> None:
    # The parent handles Ctrl-C; a worker ends when told or when its pipe closes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Before any GL context exists: Mesa reads its render thread count once (see harness.render_threads).
    configure_render_threads(min(max(workers, 1), os.cpu_count() or 1))
    try:
        runner = EpisodeRunner(config, run_id, run_dir)
    except BaseException as exc:  # noqa: BLE001
        conn.send(("fatal", f"{type(exc).__name__}: {exc}", traceback.format_exc()))
        return
    conn.send(("ready", os.getpid(), runner.backbone.describe(), runner.spec.__dict__))
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg[0] == "stop":
                break
            spec: EpisodeSpec = msg[1]
            runner.env_for(spec.task_id)  # build the env before the episode clock starts
            conn.send(("start", spec.index, runner.env_constructions))
            record = runner.run(spec)
            conn.send(("record", spec.index, record.to_json(), runner.env_constructions))
    finally:
        runner.close()


@dataclass
class _Worker:
    process: Any
    conn: Connection
    pid: int | None = None
    unit: deque[EpisodeSpec] = field(default_factory=deque)
    current: EpisodeSpec | None = None
    started_at: float | None = None
    ready: bool = False
    constructions: int = 0


class RunAborted(Exception):
    """A worker could not even start (its backbone failed to load, say): nothing can run."""


class LocalExecutor:
    """A pool of worker processes with crash replacement and per-episode timeouts."""

    def __init__(self, config: RunConfig, run_id: str, run_dir: str) -> None:
        self.config = config
        self.run_id = run_id
        self.run_dir = run_dir
        self.ctx = mp.get_context("spawn")
        self.backbone_description: dict[str, Any] | None = None
        self.env_constructions = 0
        self.pool_size = 1

    def _spawn(self) -> _Worker:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(
            target=_worker_main, args=(self.config, self.run_id, self.run_dir, child, self.pool_size), daemon=True
        )
        proc.start()
        child.close()
        return _Worker(process=proc, conn=parent, pid=proc.pid)

    def run(self, todo: list[EpisodeSpec], on_record: Callable[[EpisodeRecord], None]) -> None:
        cfg = self.config
        max_attempts = 1 + max(cfg.retries, 0)
        units = deque(deque(u) for u in work_units(todo, max(cfg.workers, 1)))
        n_workers = min(max(cfg.workers, 1), max(len(units), 1))
        self.pool_size = n_workers  # the workers really started share the cores (render and torch threads)
        workers = [self._spawn() for _ in range(n_workers)]
        retry: deque[EpisodeSpec] = deque()

        def dispatch(w: _Worker) -> None:
            if not w.unit:
                if retry:
                    w.unit.append(retry.popleft())
                elif units:
                    w.unit = units.popleft()
            if w.unit:
                spec = w.unit.popleft()
                w.current = spec
                w.started_at = None
                w.conn.send(("episode", spec))
            else:
                w.current = None

        def crash_record(spec: EpisodeSpec, kind: str, message: str) -> EpisodeRecord:
            known = (self.backbone_description or {}).get("spec", {})
            return _error_record(self.config, self.run_id, spec, kind, message, bool(known.get("privileged")))

        def replace(w: _Worker, kind: str, message: str) -> None:
            spec = w.current
            leftover = list(w.unit)
            _kill(w)
            workers.remove(w)
            if spec is not None:
                on_record(crash_record(spec, kind, message))
                if kind in RETRYABLE_ERRORS and spec.attempt < max_attempts:
                    retry.append(EpisodeSpec(spec.index, spec.task_id, spec.init_index, spec.arm, spec.stress_id,
                                             spec.attempt + 1))
            if leftover:
                units.appendleft(deque(leftover))
            if retry or units or any(x.current for x in workers):
                workers.append(self._spawn())

        try:
            while workers:
                busy = [w for w in workers if w.current is not None or not w.ready]
                if not busy and not units and not retry:
                    break
                conns = {w.conn: w for w in workers}
                sentinels = {w.process.sentinel: w for w in workers}
                ready = wait(list(conns) + list(sentinels), timeout=0.5)
                for obj in ready:
                    w = conns.get(obj) or sentinels.get(obj)
                    if w is None or w not in workers:
                        continue
                    if obj is w.conn:
                        try:
                            msg = w.conn.recv()
                        except (EOFError, OSError):
                            msg = None
                        if msg is None:
                            continue  # the sentinel reports the death
                        self._handle(w, msg, on_record, dispatch)
                    elif not w.process.is_alive():
                        code = w.process.exitcode
                        if not w.ready:
                            raise RunAborted(f"a worker exited with code {code} before it was ready")
                        why = _describe_exit(code)
                        replace(w, "WorkerCrashed", f"worker process {w.pid} died ({why}) during the episode")
                if cfg.episode_timeout:
                    now = time.monotonic()
                    for w in list(workers):
                        if w.current is not None and w.started_at is not None and now - w.started_at > cfg.episode_timeout:
                            replace(
                                w,
                                "EpisodeTimeout",
                                f"episode exceeded --episode-timeout {cfg.episode_timeout:g} s; its worker was killed",
                            )
        finally:
            for w in workers:
                try:
                    w.conn.send(("stop",))
                except (OSError, BrokenPipeError):
                    pass
            for w in workers:
                w.process.join(timeout=10)
                if w.process.is_alive():
                    _kill(w)

    def _handle(self, w: _Worker, msg: tuple, on_record: Callable[[EpisodeRecord], None], dispatch: Callable) -> None:
        kind = msg[0]
        if kind == "fatal":
            raise RunAborted(f"{msg[1]}\n{msg[2]}")
        if kind == "ready":
            w.ready = True
            self.backbone_description = self.backbone_description or {"describe": msg[2], "spec": msg[3]}
            dispatch(w)
        elif kind == "start":
            w.started_at = time.monotonic()
        elif kind == "record":
            record = record_from_json(msg[2])
            self.env_constructions += msg[3] - w.constructions
            w.constructions = msg[3]
            w.current = None
            on_record(record)
            dispatch(w)


def _kill(w: _Worker) -> None:
    """End a worker we started, by its pid."""
    if w.process.is_alive():
        try:
            os.kill(w.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    w.process.join(timeout=10)
    try:
        w.conn.close()
    except OSError:
        pass


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "unknown exit"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _error_record(
    config: RunConfig, run_id: str, spec: EpisodeSpec, kind: str, message: str, privileged: bool = False
) -> EpisodeRecord:
    """A record for an episode whose worker never reported back (it died, or was killed at its timeout)."""
    resolved = _resolved_cache(config)
    suite = resolved.suite_entry.cls()
    task = suite.task(spec.task_id)
    guard = None
    if spec.arm == "guarded" and resolved.guard_entry is not None:
        guard = guard_label(resolved.guard_entry.name, resolved.guard_params)
        privileged = privileged or bool(resolved.guard_entry.cls.privileged)
    return build_record(
        config=config,
        run_id=run_id,
        suite_name=suite.name,
        max_steps=config.max_steps if config.max_steps is not None else suite.max_steps,
        spec=spec,
        task_name=task.name,
        instruction=task.instruction,
        outcome=failed_outcome(kind, message, "worker", 0.0),
        backbone_name=resolved.backbone_entry.name,
        backbone_version=resolved.backbone_entry.cls.version,
        privileged=privileged,
        guard=guard,
        calibration_overlap=init_key(suite.name, spec.task_id, config.init_source, spec.init_index,
                                     config.init_seed) in calibration_episodes(resolved),
        backbone_facts=resolved.backbone_entry.cls.suite_facts(resolved.backbone_params, suite.name),
    )


_RESOLVED: dict[int, Any] = {}


def _resolved_cache(config: RunConfig) -> Any:
    from harness.config import resolve
    from harness.registry import build_registry

    key = id(config)
    if key not in _RESOLVED:
        _RESOLVED[key] = resolve(config, build_registry(config.plugins))
    return _RESOLVED[key]


class InProcessExecutor:
    """Runs episodes in this process (`--workers 0`): no isolation, for debugging and profiling."""

    def __init__(self, config: RunConfig, run_id: str, run_dir: str) -> None:
        self.config = config
        self.run_id = run_id
        self.run_dir = run_dir
        self.backbone_description: dict[str, Any] | None = None
        self.env_constructions = 0

    def run(self, todo: list[EpisodeSpec], on_record: Callable[[EpisodeRecord], None]) -> None:
        runner = EpisodeRunner(self.config, self.run_id, self.run_dir)
        self.backbone_description = {"describe": runner.backbone.describe(), "spec": runner.spec.__dict__}
        try:
            for unit in work_units(todo, 1):
                for spec in unit:
                    on_record(runner.run(spec))
        finally:
            self.env_constructions = runner.env_constructions
            runner.close()


def make_executor(config: RunConfig, run_id: str, run_dir: str) -> Any:
    if config.executor == "ray":
        from harness.ray_executor import RayExecutor

        return RayExecutor(config, run_id, run_dir)
    if config.workers == 0:
        return InProcessExecutor(config, run_id, run_dir)
    return LocalExecutor(config, run_id, run_dir)


# ---------------------------------------------------------------------------------------------------------------
# The run directory


def pending(config: RunConfig, existing: list[EpisodeRecord]) -> list[EpisodeSpec]:
    """Planned episodes that have no settling record yet (with the attempt number to use)."""
    max_attempts = 1 + max(config.retries, 0)
    settled: set[tuple] = set()
    attempts: dict[tuple, int] = {}
    for r in existing:
        key = (r.task_id, r.init_index, r.stress_id, r.arm)
        attempts[key] = max(attempts.get(key, 0), r.attempt)
        if is_final(r, max_attempts):
            settled.add(key)
    out = []
    for spec in plan(config):
        if spec.key in settled:
            continue
        attempt = attempts.get(spec.key, 0) + 1
        out.append(EpisodeSpec(spec.index, spec.task_id, spec.init_index, spec.arm, spec.stress_id, attempt))
    return out


def finalize_records(config: RunConfig, records_path: Path) -> list[EpisodeRecord]:
    """Rewrite records.jsonl in plan order (attempts in order) and return the records."""
    records = read_records(records_path)
    order = {spec.key: spec.index for spec in plan(config)}
    records.sort(key=lambda r: (order.get((r.task_id, r.init_index, r.stress_id, r.arm), 1 << 30), r.attempt))
    write_records_atomic(records_path, records)
    return records


def open_writer(path: Path) -> RecordWriter:
    return RecordWriter(path)


def stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
