"""Micro-batching (`harness/serving/batching.py`, behind `rcrm-harness serve`): concurrent clients' queries reach a batching
backbone in one `act_batch` call, each answered as it would be alone; a backbone that cannot batch never is."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation
from harness.serving.batching import MicroBatcher


class ToyBatching(Backbone):
    """Chunk = a function of (instruction, init index, the image); per-episode state kept by each session."""

    name = "toy-batching"
    version = "1.0"
    max_batch = 4

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.calls: list[int] = []  # sizes of the calls that reached the model, shared by every session

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=2, cameras=("agentview",))

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self._episode = (instruction, context)

    def act(self, obs: Observation) -> np.ndarray:
        self.calls.append(1)
        instruction, context = self._episode
        base = float(obs.images["agentview"].mean()) / 255.0 + 0.01 * context.init_index + 0.001 * len(instruction)
        return np.tile(np.r_[np.full(6, base), -1.0], (2, 1))

    def act_batch(self, sessions, observations):
        self.calls.append(len(sessions))
        return [Backbone.act_batch(self, [s], [o])[0] for s, o in zip(sessions, observations)]


def _obs(client: int, q: int) -> Observation:
    img = np.full((8, 8, 3), (client * 37 + q * 11) % 256, dtype=np.uint8)
    return Observation(images={"agentview": img}, proprio=np.zeros(8), robot={}, step=q)


def _context(client: int) -> EpisodeContext:
    return EpisodeContext("libero_spatial", 0, "t", client, 0, "unguarded", 10)


def _clients(backbone: Backbone, batcher: MicroBatcher, clients: int, queries: int) -> dict[int, list]:
    results: dict[int, list] = {}
    start = threading.Barrier(clients)

    def client(c: int) -> None:
        session = backbone.session()
        batcher.call(session, lambda: session.reset(f"instruction {c}", _context(c))).result(timeout=30)
        start.wait(timeout=30)
        results[c] = [batcher.query(session, _obs(c, q)).result(timeout=30).chunk.tolist() for q in range(queries)]

    threads = [threading.Thread(target=client, args=(c,)) for c in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    return results


def _alone(clients: int, queries: int) -> dict[int, list]:
    alone = ToyBatching()
    out = {}
    for c in range(clients):
        alone.reset(f"instruction {c}", _context(c))
        out[c] = [alone.act(_obs(c, q)).tolist() for q in range(queries)]
    return out


def test_concurrent_queries_share_a_forward_pass_and_get_their_own_answers():
    backbone = ToyBatching()
    batcher = MicroBatcher(backbone, max_wait_s=0.2)
    try:
        results = _clients(backbone, batcher, clients=4, queries=5)
    finally:
        batcher.close()
    assert results == _alone(4, 5)
    assert sum(batcher.batches) == 20
    assert max(batcher.batches) > 1 and max(batcher.batches) <= 4  # batched, never over the declared limit


def test_a_backbone_that_cannot_batch_is_called_once_per_query():
    backbone = ToyBatching()
    batcher = MicroBatcher(backbone, max_wait_s=0.2, max_batch=1)
    try:
        results = _clients(backbone, batcher, clients=3, queries=4)
    finally:
        batcher.close()
    assert results == _alone(3, 4)
    assert batcher.batches == [1] * 12 and set(backbone.calls) == {1}


def test_a_failing_batch_fails_each_of_its_queries_not_the_model_thread():
    class Broken(ToyBatching):
        def act(self, obs):
            raise ValueError("no GPU today")

    backbone = Broken()
    batcher = MicroBatcher(backbone, max_wait_s=0.0)
    try:
        session = backbone.session()
        batcher.call(session, lambda: session.reset("x", _context(0))).result(timeout=10)
        with pytest.raises(ValueError, match="no GPU today"):
            batcher.query(session, _obs(0, 0)).result(timeout=10)
        assert batcher.call(session, lambda: "still serving").result(timeout=10) == "still serving"
    finally:
        batcher.close()
