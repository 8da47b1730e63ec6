"""`--executor ray`: workers are Ray actors, on this machine or on a cluster.

Ray is the engine: it starts the worker processes (actors) on the cluster's nodes, ships each episode to one and its
record back. Each actor holds one `EpisodeRunner` (backbone loaded once, one warm env), exactly as a local worker
does, and the scheduler (`harness.pipeline.executors.scheduler`) feeds it one episode at a time, so records stream to
records.jsonl as episodes finish and a resumed run skips what is there. An actor that dies (segfault, OOM kill,
lost node) shows as a Ray error on its next answer.

Without `--address` a private Ray instance is started on this machine: `--workers` CPUs, no dashboard, no metrics
export, usage statistics off, every service on 127.0.0.1. What such an instance listens on (measured with Ray
2.61): the GCS, the raylet's node manager and object manager, one gRPC port per worker process and the driver,
and the runtime-env agent's HTTP port, all on the node's IP, and Ray makes `_node_ip_address="127.0.0.1"` into the
machine's network address unless it believes clusters are unsupported here (`RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`,
its switch for macOS and Windows, set for a private instance only): with it every one of them binds 127.0.0.1.
No dashboard, dashboard agent, metrics exporter or Ray client server is started. With `--address` (e.g. `ray://head:10001` or `auto`) the driver
joins that cluster and starts `--workers` actors there; `--save-trajectories` and `--video` files are then written
on the node that ran the episode (use a shared filesystem for the run directory).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Any

from harness.pipeline.config import RunConfig
from harness.errors import UsageError
from harness.pipeline.executors.scheduler import Event, Transport
from harness.pipeline.plan import EpisodeSpec

# Environment the actors need whether or not they share this machine's environment (a remote cluster does not).
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "RCRM_HARNESS_GL_OK", "RCRM_HARNESS_PLUGINS", "RCRM_HARNESS_RESET",
                 "LP_NUM_THREADS")
QUIET_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_enable_metrics_collection": "0"}
# Read by Ray when it is imported (and by the processes it starts): a private instance's node IP is the loopback.
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


class EpisodeActor:
    """One worker slot: an `EpisodeRunner` that keeps its backbone loaded and its env warm."""

    def __init__(self, config: RunConfig, run_id: str, run_dir: str, workers_here: int) -> None:
        from harness.infra.render_threads import configure_render_threads
        from harness.pipeline.worker import EpisodeRunner

        configure_render_threads(workers_here)
        self.runner = EpisodeRunner(config, run_id, run_dir)

    def ready(self) -> dict[str, Any]:
        return {"describe": self.runner.backbone.describe(), "spec": dict(self.runner.spec.__dict__)}

    def prepare(self, task_id: int) -> tuple[int, float]:
        build_s = self.runner.prepare(task_id)
        return self.runner.env_constructions, build_s

    def run(self, spec: EpisodeSpec) -> tuple[str, int]:
        record = self.runner.run(spec)
        return record.to_json(), self.runner.env_constructions


@dataclass
class _Actor:
    actor: Any


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError("--executor ray needs Ray: pip install 'rcrm-harness[ray]'") from None
    return ray


class RayTransport(Transport):
    noun = "actor"

    def __init__(self, config: RunConfig, run_id: str, run_dir: str) -> None:
        self.config = config
        self.run_id = run_id
        self.run_dir = run_dir
        self.private = not config.address or config.address == "local"
        if self.private:
            os.environ[LOOPBACK_ENV] = "0"
        self._ray = import_ray()
        if self.private:
            constants = getattr(getattr(self._ray, "_private", None), "ray_constants", None)
            if getattr(constants, "ENABLE_RAY_CLUSTER", False):  # Ray was imported before the variable was set
                constants.ENABLE_RAY_CLUSTER = False
        self._actor_cls: Any = None
        self.workers_here = 1
        self.connected = False
        # Every answer awaited: object ref -> (actor, event kind it becomes).
        self.inflight: dict[Any, tuple[_Actor, str]] = {}

    def open(self, workers: int) -> None:
        """Join `--address` or start a private local instance."""
        ray = self._ray
        for key, value in QUIET_ENV.items():
            os.environ.setdefault(key, value)
        env_vars = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
        runtime_env = {"env_vars": env_vars} if env_vars else None
        common = {"runtime_env": runtime_env, "log_to_driver": False, "configure_logging": False,
                  "ignore_reinit_error": False}
        if not self.private:
            ray.init(address=self.config.address, **common)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1",
                     _system_config={"enable_metrics_collection": False}, **common)
            self.workers_here = workers  # render threads: split this machine's cores only when we fill it
            node_ip = ray.util.get_node_ip_address()
            if not node_ip.startswith("127."):
                print(f"warning: the private Ray instance listens on {node_ip}, not the loopback",
                      file=sys.stderr, flush=True)
        self.connected = True

    def spawn(self, first_task: int | None) -> _Actor:
        if self._actor_cls is None:
            self._actor_cls = self._ray.remote(num_cpus=1, max_restarts=0)(EpisodeActor)
        handle = _Actor(self._actor_cls.remote(self.config, self.run_id, self.run_dir, self.workers_here))
        self.inflight[handle.actor.ready.remote()] = (handle, "ready")
        if first_task is not None:
            handle.actor.prepare.remote(first_task)  # its answer is not needed: the episode's own prepare follows
        return handle

    def send(self, handle: _Actor, spec: EpisodeSpec) -> None:
        # Two calls, run in order by the actor: the first answers when the env is built (the episode clock starts).
        self.inflight[handle.actor.prepare.remote(spec.task_id)] = (handle, "started")
        self.inflight[handle.actor.run.remote(spec)] = (handle, "record")

    def wait(self, timeout: float) -> list[Event]:
        ray = self._ray
        if not self.inflight:
            return []
        done, _ = ray.wait(list(self.inflight), num_returns=1, timeout=timeout)
        events = []
        for ref in done:
            if ref not in self.inflight:
                continue
            handle, kind = self.inflight.pop(ref)
            try:
                events.append(Event(handle, kind, ray.get(ref)))
            except ray.exceptions.RayError as exc:
                self._forget(handle)
                if kind == "ready":
                    events.append(Event(handle, "fatal", f"a Ray actor could not start: {exc}"))
                elif isinstance(exc, ray.exceptions.RayTaskError):  # EpisodeRunner.run does not raise: a bug
                    events.append(Event(handle, "died", f"the episode raised outside the episode loop: {exc}"))
                else:
                    first = str(exc).splitlines()[0] if str(exc) else ""
                    events.append(Event(handle, "died",
                                        f"Ray actor died during the episode: {type(exc).__name__}: {first}"))
        return events

    def _forget(self, handle: _Actor) -> None:
        for ref in [r for r, (h, _) in self.inflight.items() if h is handle]:
            del self.inflight[ref]

    def kill(self, handle: _Actor) -> None:
        self._forget(handle)
        try:
            self._ray.kill(handle.actor, no_restart=True)
        except Exception:  # noqa: BLE001 - already gone
            pass

    def close(self, handles: list[Any]) -> None:
        for handle in handles:
            self.kill(handle)
        if self.connected:
            self.connected = False
            self._ray.shutdown()
