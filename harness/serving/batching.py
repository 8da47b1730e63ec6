"""Micro-batching for `rcrm-harness serve`: the queries of several clients go through the model together.

Every call into the served backbone runs on one thread, the model's (torch and most backbones are not safe to call
from several threads at once, and one thread keeps one forward pass at a time on the device). Each connection
submits its resets and queries here; the model thread takes the oldest waiting query, then waits at most
`max_wait_s` for others to arrive while fewer than `backbone.max_batch` are waiting, and answers them all with one
`act_batch` call. A backbone that declares no batching (`max_batch = 1`) is called once per query, in arrival
order, without waiting. Resets run in arrival order between batches.

Batching is opt-in (`serve --max-batch auto|N`; the default is 1): a batched forward pass equals the lone ones only
up to float rounding (for a tiny LeRobot ACT on a CPU, 3e-8), and which queries arrive together depends on timing,
so records of a batched server are not bit-reproducible. Unbatched, a served backbone's records equal in-process ones.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.interfaces.backbone import Backbone, Observation


@dataclass
class _Job:
    future: Future
    session: Backbone
    obs: Observation | None = None  # None: a control call (`run`) rather than a query
    run: Callable[[], Any] | None = None
    enqueued: float = field(default_factory=time.perf_counter)


@dataclass(frozen=True)
class Answer:
    """A query's chunk, with what it cost on the server."""

    chunk: np.ndarray
    batch_size: int
    wait_s: float  # from submission to the start of its forward pass
    infer_s: float  # the forward pass it was part of


class MicroBatcher:
    """Owns the model thread of one loaded backbone."""

    def __init__(self, backbone: Backbone, max_wait_s: float = 0.005, max_batch: int | None = None) -> None:
        self.backbone = backbone
        self.max_wait_s = max(0.0, max_wait_s)
        declared = max(1, int(getattr(backbone, "max_batch", 1)))
        self.limit = declared if max_batch is None else max(1, min(int(max_batch), declared))
        self.batches: list[int] = []  # the size of every forward pass, for tests and benchmarks
        self._jobs: queue.Queue[_Job | None] = queue.Queue()
        self._thread = threading.Thread(target=self._loop, name="model", daemon=True)
        self._thread.start()

    # -- called from any thread -------------------------------------------------------------------------------------
    def call(self, session: Backbone, fn: Callable[[], Any]) -> Future:
        """Run `fn` (a session's reset, say) on the model thread, after everything submitted before it."""
        job = _Job(Future(), session, run=fn)
        self._jobs.put(job)
        return job.future

    def query(self, session: Backbone, obs: Observation) -> Future:
        """A future for `session`'s chunk (an `Answer`), batched with whatever else is waiting."""
        job = _Job(Future(), session, obs=obs)
        self._jobs.put(job)
        return job.future

    def close(self) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=10)

    # -- the model thread -------------------------------------------------------------------------------------------
    def _loop(self) -> None:
        pending: list[_Job | None] = []  # taken from the queue while a batch was being collected, not yet run
        while True:
            job = pending.pop(0) if pending else self._jobs.get()
            if job is None:
                return
            if job.obs is None:
                self._control(job)
                continue
            batch = [job]
            deadline = time.perf_counter() + self.max_wait_s
            while len(batch) < self.limit:
                remaining = deadline - time.perf_counter()
                try:
                    nxt = self._jobs.get(timeout=remaining) if remaining > 0 else self._jobs.get_nowait()
                except queue.Empty:
                    break
                if nxt is None or nxt.obs is None:
                    pending.append(nxt)  # a reset, or the end: after this batch, in arrival order
                    break
                batch.append(nxt)
            self._answer(batch)

    def _control(self, job: _Job) -> None:
        try:
            assert job.run is not None
            job.future.set_result(job.run())
        except BaseException as exc:  # noqa: BLE001 - the connection that asked reports it
            job.future.set_exception(exc)

    def _answer(self, batch: list[_Job]) -> None:
        started = time.perf_counter()
        try:
            if len(batch) == 1:
                chunks = [batch[0].session.act(batch[0].obs)]
            else:
                chunks = self.backbone.act_batch([j.session for j in batch], [j.obs for j in batch])
            if len(chunks) != len(batch):
                raise ValueError(f"act_batch returned {len(chunks)} chunks for {len(batch)} queries")
        except BaseException as exc:  # noqa: BLE001 - every query of the batch fails with the backbone's error
            for j in batch:
                j.future.set_exception(exc)
            self.batches.append(len(batch))
            return
        infer = time.perf_counter() - started
        self.batches.append(len(batch))
        for j, chunk in zip(batch, chunks):
            j.future.set_result(Answer(np.asarray(chunk), len(batch), started - j.enqueued, infer))
