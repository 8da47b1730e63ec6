"""Optional batching hook: one backbone answers the queries of several workers in one call.

A backbone that can batch (a LeRobot policy on a GPU, say) implements `BatchingBackbone`: a `max_batch` and
`act_batch(requests)`, which returns one chunk per request, each exactly what `act` would have returned for that
request alone (same instruction, context and observation). Backbones without it are served one query at a time by
their own worker, as always; that stays the default (OpenVLA-OFT supports batch size 1 only).

The transport is deliberately small: `BatchServer` owns the backbone and one `multiprocessing` connection per
worker; `BatchClient` stands in for the backbone inside a worker (it is a `Backbone`: `reset` remembers the
episode, `act` sends the query and waits). The server collects the queries that are waiting, gives the others
`max_wait_s` to arrive when the batch is not full, and calls `act_batch` once.

What exists and what does not: the interface, the server, the client and a test with a toy batching backbone over
real processes (`tests/test_workers_batching.py`). The local process pool does not start a server yet: wiring it
in means one extra process holding the backbone and `EpisodeRunner` building a `BatchClient` instead of the
backbone, which the pool's crash handling must then cover too.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol, runtime_checkable

import numpy as np

from harness.backbone import Backbone, BackboneSpec, EpisodeContext, Observation


@dataclass
class BatchRequest:
    """One query: which episode asks (for backbones that keep per-episode state) and what it sees."""

    instruction: str
    context: EpisodeContext
    obs: Observation


@runtime_checkable
class BatchingBackbone(Protocol):
    """What a backbone adds to be served in batches."""

    max_batch: int

    def act_batch(self, requests: Sequence[BatchRequest]) -> list[np.ndarray]:
        """One chunk per request, in order; each equal to what a lone query would get."""
        ...


def batch_size(backbone: Any) -> int:
    """How many queries `backbone` takes at once (1 unless it implements `BatchingBackbone`)."""
    if isinstance(backbone, BatchingBackbone):
        return max(1, int(backbone.max_batch))
    return 1


@dataclass
class BatchServer:
    """Serves one backbone to the workers at the other ends of `conns` until every one has closed."""

    backbone: Any
    conns: list[Connection]
    max_wait_s: float = 0.005
    batches: list[int] = field(default_factory=list)  # size of every call made, for tests and benchmarks

    def __post_init__(self) -> None:
        if not isinstance(self.backbone, BatchingBackbone):
            raise TypeError(f"{type(self.backbone).__name__} does not implement BatchingBackbone (max_batch, act_batch)")

    def serve(self) -> None:
        open_conns = list(self.conns)
        limit = batch_size(self.backbone)
        while open_conns:
            waiting: list[tuple[Connection, BatchRequest]] = []
            deadline = None
            while len(waiting) < limit:
                idle = [c for c in open_conns if all(c is not w for w, _ in waiting)]
                if not idle:
                    break
                timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
                ready = wait(idle, timeout)
                if not ready:
                    break
                for conn in ready:
                    try:
                        waiting.append((conn, conn.recv()))
                    except (EOFError, OSError):
                        open_conns.remove(conn)
                deadline = deadline or time.monotonic() + self.max_wait_s
            if waiting:
                self._answer(waiting[:limit])
                for conn, request in waiting[limit:]:  # over the limit: served first next round
                    self._answer([(conn, request)])

    def _answer(self, waiting: list[tuple[Connection, BatchRequest]]) -> None:
        requests = [r for _, r in waiting]
        try:
            chunks = self.backbone.act_batch(requests)
            if len(chunks) != len(requests):
                raise ValueError(f"act_batch returned {len(chunks)} chunks for {len(requests)} requests")
            replies: list[Any] = [("ok", np.asarray(c)) for c in chunks]
        except Exception as exc:  # noqa: BLE001 - the worker's episode records it, as if act() had raised
            replies = [("error", f"{type(exc).__name__}: {exc}")] * len(waiting)
        self.batches.append(len(waiting))
        for (conn, _), reply in zip(waiting, replies):
            conn.send(reply)


class BatchClient(Backbone):
    """The backbone as a worker sees it when a `BatchServer` holds the real one."""

    name = "batch-client"
    version = "1.0"

    def __init__(self, conn: Connection, spec: BackboneSpec) -> None:
        super().__init__(None)
        self._conn = conn
        self._spec = spec
        self._episode: tuple[str, EpisodeContext] | None = None

    def spec(self) -> BackboneSpec:
        return self._spec

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self._episode = (instruction, context)

    def act(self, obs: Observation) -> np.ndarray:
        if self._episode is None:
            raise RuntimeError("act() before reset()")
        # The privileged view holds the live simulator; it cannot cross a process boundary.
        self._conn.send(BatchRequest(*self._episode, obs.replace(privileged=None)))
        status, value = self._conn.recv()
        if status != "ok":
            raise RuntimeError(f"batched backbone failed: {value}")
        return value

    def close(self) -> None:
        self._conn.close()
