"""The batching hook: several worker processes' queries reach a batching backbone in one call, with the answers
each would have had alone."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

from harness.backbone import Backbone, BackboneSpec, EpisodeContext, Observation
from harness.batching import BatchClient, BatchRequest, BatchServer, batch_size


class ToyBatching(Backbone):
    """Chunk = a function of (instruction, init index, the image, proprio); batches up to 4."""

    name = "toy-batching"
    version = "1.0"
    max_batch = 4

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=2, cameras=("agentview",))

    def _one(self, instruction: str, context: EpisodeContext, obs: Observation) -> np.ndarray:
        base = float(obs.images["agentview"].mean()) / 255.0 + 0.01 * context.init_index + 0.001 * len(instruction)
        return np.tile(np.r_[np.full(6, base), -1.0], (2, 1))

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self._episode = (instruction, context)

    def act(self, obs: Observation) -> np.ndarray:
        return self._one(*self._episode, obs)

    def act_batch(self, requests):
        return [self._one(r.instruction, r.context, r.obs) for r in requests]


def _obs(worker: int, q: int) -> Observation:
    img = np.full((8, 8, 3), (worker * 37 + q * 11) % 256, dtype=np.uint8)
    return Observation(images={"agentview": img}, proprio=np.zeros(8), robot={}, step=q)


def _context(worker: int) -> EpisodeContext:
    return EpisodeContext("libero_spatial", 0, "t", worker, 0, "unguarded", 10)


def _client(conn, worker: int, queries: int, out) -> None:
    client = BatchClient(conn, ToyBatching(None).spec())
    client.reset(f"instruction {worker}", _context(worker))
    out.put((worker, [client.act(_obs(worker, q)).tolist() for q in range(queries)]))
    client.close()


def test_a_plain_backbone_is_served_one_at_a_time():
    from plugins.baselines import Zero

    assert batch_size(Zero(None)) == 1
    assert batch_size(ToyBatching(None)) == 4
    with pytest.raises(TypeError, match="BatchingBackbone"):
        BatchServer(Zero(None), [])


def test_queries_of_several_processes_are_batched_and_answered_as_alone():
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    workers, queries = 3, 6
    server_ends, procs = [], []
    for w in range(workers):
        here, there = ctx.Pipe()
        p = ctx.Process(target=_client, args=(there, w, queries, out), daemon=True)
        p.start()
        there.close()
        server_ends.append(here)
        procs.append(p)
    server = BatchServer(ToyBatching(None), server_ends, max_wait_s=0.5)
    server.serve()
    results = dict(out.get(timeout=60) for _ in range(workers))
    for p in procs:
        p.join(timeout=30)
    alone = ToyBatching(None)
    for w in range(workers):
        alone.reset(f"instruction {w}", _context(w))
        expected = [alone.act(_obs(w, q)).tolist() for q in range(queries)]
        assert results[w] == expected
    assert sum(server.batches) == workers * queries
    assert max(server.batches) > 1  # several workers' queries went in one call
    assert max(server.batches) <= 4


def test_a_failing_batch_fails_each_query_not_the_server():
    class Broken(ToyBatching):
        def act_batch(self, requests):
            raise ValueError("no GPU today")

    here, there = mp.Pipe()
    client = BatchClient(there, Broken(None).spec())
    client.reset("x", _context(0))
    here_server = BatchServer(Broken(None), [here])
    there.send(BatchRequest("x", _context(0), _obs(0, 0)))
    import threading

    t = threading.Thread(target=here_server.serve)
    t.start()
    status, message = client._conn.recv()
    assert status == "error" and "no GPU today" in message
    there.close()
    t.join(timeout=10)
    assert not t.is_alive()
