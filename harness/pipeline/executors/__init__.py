"""Where a run's episodes run: one scheduler (`scheduler.py`) over a transport per kind of worker.

    local      worker processes on this machine (`local.py`, the default)
    ray        Ray actors, on this machine or a cluster (`ray.py`, `--executor ray`)
    in-process this process (`inprocess.py`, `--workers 0`)
"""

from __future__ import annotations

from harness.pipeline.config import RunConfig
from harness.pipeline.executors.scheduler import RunAborted, Scheduler, Transport


def make_executor(config: RunConfig, run_id: str, run_dir: str) -> Scheduler:
    """The scheduler over the transport the config asks for."""

    def transport() -> Transport:
        if config.executor == "ray":
            from harness.pipeline.executors.ray import RayTransport

            return RayTransport(config, run_id, run_dir)
        if config.workers == 0:
            from harness.pipeline.executors.inprocess import InProcessTransport

            return InProcessTransport(config, run_id, run_dir)
        from harness.pipeline.executors.local import LocalTransport

        return LocalTransport(config, run_id, run_dir)

    if config.executor == "ray":
        from harness.pipeline.executors.ray import import_ray

        import_ray()  # refuse a missing Ray before anything runs, as one line
    return Scheduler(config, run_id, transport)


__all__ = ["RunAborted", "Scheduler", "make_executor"]
