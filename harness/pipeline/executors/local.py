"""`--executor local`: workers are processes on this machine, spoken to over a pipe.

A worker that dies (segfault, OOM kill) shows as its process sentinel; one over its timeout is killed by pid.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from harness.pipeline.config import RunConfig
from harness.pipeline.executors.scheduler import Event, Transport
from harness.pipeline.plan import EpisodeSpec
from harness.infra.render_threads import configure_render_threads


def worker_main(config: RunConfig, run_id: str, run_dir: str, conn: Connection, workers: int,
                first_task: int | None) -> None:
    # The parent handles Ctrl-C; a worker ends when told or when its pipe closes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Before any GL context exists: Mesa reads its render thread count once (see harness.infra.render_threads).
    configure_render_threads(min(max(workers, 1), os.cpu_count() or 1))
    from harness.pipeline.worker import EpisodeRunner

    try:
        runner = EpisodeRunner(config, run_id, run_dir)
    except BaseException as exc:  # noqa: BLE001
        conn.send(("fatal", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
        return
    conn.send(("ready", {"describe": runner.backbone.describe(), "spec": runner.spec.__dict__}))
    try:
        build_s = runner.prepare(first_task) if first_task is not None else 0.0
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg[0] == "stop":
                break
            spec: EpisodeSpec = msg[1]
            build_s += runner.prepare(spec.task_id)  # the env is built before the episode clock starts
            conn.send(("started", (runner.env_constructions, build_s)))
            build_s = 0.0
            record = runner.run(spec)
            conn.send(("record", (record.to_json(), runner.env_constructions)))
    finally:
        runner.close()


@dataclass
class _Process:
    process: Any
    conn: Connection
    ready: bool = False


class LocalTransport(Transport):
    def __init__(self, config: RunConfig, run_id: str, run_dir: str) -> None:
        self.config = config
        self.run_id = run_id
        self.run_dir = run_dir
        self.ctx = mp.get_context("spawn")
        self.pool_size = 1
        self.workers: list[_Process] = []

    def open(self, workers: int) -> None:
        self.pool_size = workers  # the workers really started share the cores (render and torch threads)

    def spawn(self, first_task: int | None) -> _Process:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=worker_main, daemon=True, args=(
            self.config, self.run_id, self.run_dir, child, self.pool_size, first_task))
        proc.start()
        child.close()
        worker = _Process(proc, parent)
        self.workers.append(worker)
        return worker

    def send(self, handle: _Process, spec: EpisodeSpec) -> None:
        handle.conn.send(("episode", spec))

    def wait(self, timeout: float) -> list[Event]:
        conns = {w.conn: w for w in self.workers}
        sentinels = {w.process.sentinel: w for w in self.workers}
        events = []
        for obj in wait(list(conns) + list(sentinels), timeout=timeout):
            if obj in conns:
                w = conns[obj]
                try:
                    kind, payload = w.conn.recv()
                except (EOFError, OSError):
                    continue  # the sentinel reports the death
                w.ready = w.ready or kind == "ready"
                events.append(Event(w, kind, payload))
            else:
                w = sentinels[obj]
                if w.process.is_alive() or any(e.handle is w and e.kind == "fatal" for e in events):
                    continue
                code = w.process.exitcode
                self.workers.remove(w)
                if not w.ready:
                    events.append(Event(w, "fatal", f"a worker exited with code {code} before it was ready"))
                else:
                    events.append(Event(w, "died", f"worker process {w.process.pid} died ({describe_exit(code)}) "
                                                   f"during the episode"))
        return events

    def kill(self, handle: _Process) -> None:
        if handle in self.workers:
            self.workers.remove(handle)
        _kill(handle)

    def close(self, handles: list[Any]) -> None:
        for w in self.workers:
            try:
                w.conn.send(("stop",))
            except (OSError, BrokenPipeError):
                pass
        for w in self.workers:
            w.process.join(timeout=10)
            if w.process.is_alive():
                _kill(w)
        self.workers.clear()


def _kill(w: _Process) -> None:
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


def describe_exit(code: int | None) -> str:
    if code is None:
        return "unknown exit"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"
