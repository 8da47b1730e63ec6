"""`--workers 0`: the one worker is this process (no isolation: a crash ends the run; for debugging, profiling)."""

from __future__ import annotations

from typing import Any

from harness.pipeline.config import RunConfig
from harness.pipeline.executors.scheduler import Event, Transport
from harness.pipeline.plan import EpisodeSpec


class InProcessTransport(Transport):
    def __init__(self, config: RunConfig, run_id: str, run_dir: str) -> None:
        self.config = config
        self.run_id = run_id
        self.run_dir = run_dir
        self.runner: Any = None
        self.events: list[Event] = []

    def spawn(self, first_task: int | None) -> object:
        from harness.pipeline.worker import EpisodeRunner

        self.runner = EpisodeRunner(self.config, self.run_id, self.run_dir)
        handle = object()
        self.events.append(Event(handle, "ready", {"describe": self.runner.backbone.describe(),
                                                   "spec": self.runner.spec.__dict__}))
        return handle

    def send(self, handle: Any, spec: EpisodeSpec) -> None:
        # The episode runs here and now; its events wait for the scheduler's next `wait`.
        build_s = self.runner.prepare(spec.task_id)
        self.events.append(Event(handle, "started", (self.runner.env_constructions, build_s)))
        record = self.runner.run(spec)
        self.events.append(Event(handle, "record", (record.to_json(), self.runner.env_constructions)))

    def wait(self, timeout: float) -> list[Event]:
        events, self.events = self.events, []
        return events

    def kill(self, handle: Any) -> None:
        self.close([handle])

    def close(self, handles: list[Any]) -> None:
        if self.runner is not None:
            self.runner.close()
            self.runner = None
