"""The one scheduler: hands the run's episodes to workers, streams their records, replaces workers that die.

Every executor (`local` processes, `ray` actors, `--workers 0` in-process) is this scheduler over a `Transport`,
the part that starts a worker, sends it an episode and reports what happened (`Event`). So dispatch, retries,
timeouts, crash records and the assignment of work are written once, and a record does not depend on where its
episode ran.

Assignment (`WorkQueue`): the unit of work is a pair group (the arms of one pair, `harness.pipeline.plan.pair_groups`), and
a worker keeps the env of the task it works on, because building one costs seconds (3-9 s here) against an episode's
2-3 s. A worker takes the next group of its own task; when that task has none left it takes the task with the most
episodes left per worker already on it (an untouched task first), and joins a task another worker is on only when
the episodes left there take longer than building the env would (`left x episode time > workers on it x build
time`, both measured as the run goes). A joining worker takes groups from the back of the task, the one already
there from the front, so the task ends on both at once: no worker idles while another has a tail of work that
would be worth splitting. Each worker is given its first group when it is started, and builds that env while it
and the rest of the run start up.

Failures are data: a worker that dies yields a `WorkerCrashed` record for the episode it was running and a retry on
a replacement (`--retries`); an episode over `--episode-timeout` kills its worker and is recorded as
`EpisodeTimeout`. A worker that cannot even start ends the run (`RunAborted`).
"""

from __future__ import annotations

import abc
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from harness.pipeline.config import RunConfig
from harness.pipeline.executors.crash import CrashRecords
from harness.pipeline.plan import RETRYABLE_ERRORS, EpisodeSpec, max_attempts, pair_groups
from harness.results.records import EpisodeRecord, record_from_json

POLL_S = 0.5


class RunAborted(Exception):
    """A worker could not even start (its backbone failed to load, say): nothing can run."""


@dataclass
class Event:
    """What a transport saw of one worker. kinds and payloads:

    ready   {"describe": backbone.describe(), "spec": backbone spec as a dict}
    started (env constructions so far, seconds spent building an env for this episode): the episode clock starts
    record  (record as JSON, env constructions so far)
    died    a message: the worker is gone (the episode it was running gets a crash record)
    fatal   a message: the worker could not start (the run ends)
    """

    handle: Any
    kind: str
    payload: Any = None


class Transport(abc.ABC):
    """How one kind of executor starts workers and talks to them; the scheduler decides what they do."""

    noun = "worker"  # in timeout messages: "its worker was killed"

    def open(self, workers: int) -> None:
        """Before the first worker: `workers` is how many will run at once."""

    @abc.abstractmethod
    def spawn(self, first_task: int | None) -> Any:
        """Start a worker (returns its handle); it may build `first_task`'s env before its first episode arrives."""

    @abc.abstractmethod
    def send(self, handle: Any, spec: EpisodeSpec) -> None:
        """Give a ready worker one episode."""

    @abc.abstractmethod
    def wait(self, timeout: float) -> list[Event]:
        """The events of the next `timeout` seconds (returns at the first)."""

    @abc.abstractmethod
    def kill(self, handle: Any) -> None:
        """End one worker now; no event of it follows."""

    @abc.abstractmethod
    def close(self, handles: list[Any]) -> None:
        """End the remaining workers (the run is over, or failed)."""


@dataclass
class Slot:
    handle: Any
    group: deque[EpisodeSpec] = field(default_factory=deque)
    task: int | None = None  # the task whose env the worker holds (or is building)
    current: EpisodeSpec | None = None
    started_at: float | None = None
    ready: bool = False
    constructions: int = 0

    @property
    def busy(self) -> bool:
        return self.current is not None or bool(self.group)


class WorkQueue:
    """The pair groups not yet handed out, by task; see the module docstring for the rule of `take`."""

    def __init__(self, todo: list[EpisodeSpec]) -> None:
        self.groups: dict[int, deque[list[EpisodeSpec]]] = {t: deque(g) for t, g in pair_groups(todo).items()}
        self.order = {t: i for i, t in enumerate(self.groups)}

    def __bool__(self) -> bool:
        return any(self.groups.values())

    def count(self) -> int:
        return sum(len(g) for g in self.groups.values())

    def episodes_left(self, task: int) -> int:
        return sum(len(g) for g in self.groups.get(task, ()))

    def put_back(self, specs: list[EpisodeSpec]) -> None:
        """Episodes a dead worker did not finish: first in line for their task."""
        for spec in reversed(specs):
            queue = self.groups.setdefault(spec.task_id, deque())
            if queue and queue[0][0].pair == spec.pair:
                queue[0].insert(0, spec)
            else:
                queue.appendleft([spec])
            self.order.setdefault(spec.task_id, len(self.order))

    def take(self, own_task: int | None, working: Counter, episode_s: float | None,
             build_s: float | None) -> list[EpisodeSpec] | None:
        if own_task is not None and self.groups.get(own_task):
            return self.groups[own_task].popleft()
        open_tasks = [t for t, g in self.groups.items() if g]
        if not open_tasks:
            return None
        task = max(open_tasks, key=lambda t: (self.episodes_left(t) / (working[t] + 1), -self.order[t]))
        others = working[task]
        if not others:
            return self.groups[task].popleft()
        if episode_s is not None and build_s is not None and self.episodes_left(task) * episode_s <= others * build_s:
            return None  # the workers there finish it sooner than this one could build its env
        return self.groups[task].pop()


class Scheduler:
    """An executor: the run's episodes over one transport's workers."""

    def __init__(self, config: RunConfig, run_id: str, transport_factory: Callable[[], Transport]) -> None:
        self.config = config
        self.crash_records = CrashRecords(config, run_id)
        self.transport_factory = transport_factory
        self.backbone_description: dict[str, Any] | None = None
        self.env_constructions = 0
        self.transport: Transport | None = None
        self.slots: list[Slot] = []
        self.queue: WorkQueue | None = None
        self._episode_s: list[float] = []
        self._build_s: list[float] = []

    # -- start-up --------------------------------------------------------------------------------------------------
    def start(self, todo: list[EpisodeSpec]) -> None:
        """Start the workers (each building its first env) while the caller finishes its own start-up."""
        if self.queue is not None:
            return
        self.queue = WorkQueue(todo)
        n = min(max(self.config.workers, 1), self.queue.count())
        if n == 0:
            return
        self.transport = self.transport_factory()
        self.transport.open(n)
        for _ in range(n):
            self._spawn()

    def _spawn(self) -> None:
        assert self.transport is not None and self.queue is not None
        group = self.queue.take(None, self._working(), self._mean(self._episode_s), self._mean(self._build_s))
        task = group[0].task_id if group else None
        slot = Slot(handle=self.transport.spawn(task), group=deque(group or ()), task=task)
        self.slots.append(slot)

    # -- the run ---------------------------------------------------------------------------------------------------
    def run(self, todo: list[EpisodeSpec], on_record: Callable[[EpisodeRecord], None]) -> None:
        self.start(todo)
        if self.transport is None:
            return
        try:
            while self.slots:
                if not self.queue and not any(s.busy for s in self.slots):
                    break
                for event in self.transport.wait(POLL_S):
                    slot = next((s for s in self.slots if s.handle is event.handle), None)
                    if slot is not None:
                        self._handle(slot, event, on_record)
                self._end_overdue(on_record)
                for slot in list(self.slots):
                    if slot.ready and not slot.busy:
                        self._dispatch(slot)
        finally:
            self.close()

    def close(self) -> None:
        """End every worker (the run is over, or its start-up failed after `start`)."""
        if self.transport is not None:
            self.transport.close([s.handle for s in self.slots])
        self.slots.clear()

    def _handle(self, slot: Slot, event: Event, on_record: Callable[[EpisodeRecord], None]) -> None:
        if event.kind == "fatal":
            raise RunAborted(event.payload)
        if event.kind == "ready":
            slot.ready = True
            self.backbone_description = self.backbone_description or event.payload
            self._dispatch(slot)
        elif event.kind == "started":
            slot.started_at = time.monotonic()
            if event.payload[1] > 0:
                self._build_s.append(event.payload[1])
        elif event.kind == "record":
            record_json, constructions = event.payload
            self.env_constructions += constructions - slot.constructions
            slot.constructions = constructions
            if slot.started_at is not None:
                self._episode_s.append(time.monotonic() - slot.started_at)
            slot.current = None
            on_record(record_from_json(record_json))
            self._dispatch(slot)
        elif event.kind == "died":
            if not slot.ready:
                raise RunAborted(event.payload)
            self._replace(slot, "WorkerCrashed", event.payload, on_record)

    def _dispatch(self, slot: Slot) -> None:
        assert self.transport is not None and self.queue is not None
        if not slot.group:
            group = self.queue.take(slot.task, self._working(exclude=slot), self._mean(self._episode_s),
                                    self._mean(self._build_s))
            if group is None:
                slot.current = None
                return
            slot.group = deque(group)
            slot.task = group[0].task_id
        slot.current = slot.group.popleft()
        slot.started_at = None
        self.transport.send(slot.handle, slot.current)

    def _end_overdue(self, on_record: Callable[[EpisodeRecord], None]) -> None:
        limit = self.config.episode_timeout
        if not limit:
            return
        now = time.monotonic()
        noun = self.transport.noun if self.transport else "worker"
        for slot in list(self.slots):
            if slot.current is not None and slot.started_at is not None and now - slot.started_at > limit:
                self._replace(slot, "EpisodeTimeout",
                              f"episode exceeded --episode-timeout {limit:g} s; its {noun} was killed", on_record)

    def _replace(self, slot: Slot, kind: str, message: str, on_record: Callable[[EpisodeRecord], None]) -> None:
        """End `slot`'s worker; its episode gets a record (and a retry, for a crash); a fresh worker takes over."""
        assert self.transport is not None and self.queue is not None
        spec, leftover = slot.current, list(slot.group)
        self.transport.kill(slot.handle)
        self.slots.remove(slot)
        if spec is not None:
            privileged = bool(((self.backbone_description or {}).get("spec") or {}).get("privileged"))
            on_record(self.crash_records.make(spec, kind, message, privileged))
            if kind in RETRYABLE_ERRORS and spec.attempt < max_attempts(self.config):
                leftover.insert(0, spec.next_attempt())
        self.queue.put_back(leftover)
        if self.queue:
            self._spawn()

    # -- estimates -------------------------------------------------------------------------------------------------
    def _working(self, exclude: Slot | None = None) -> Counter:
        return Counter(s.task for s in self.slots if s is not exclude and s.busy and s.task is not None)

    @staticmethod
    def _mean(values: list[float]) -> float | None:
        return sum(values) / len(values) if values else None
