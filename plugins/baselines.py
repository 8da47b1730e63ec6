"""Baselines that must fail: the dummy action forever, and uniform random actions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.interfaces.backbone import DUMMY_ACTION, Backbone, BackboneSpec, EpisodeContext, Observation, chunk_size_param
from harness.interfaces.params import param
from harness.infra.rng import keyed_generator


class Zero(Backbone):
    name = "zero"
    version = "1.0"
    summary = "the LIBERO dummy action [0,0,0,0,0,0,-1] forever (no motion, gripper open); must fail"

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=1, cameras=(), privileged=False, proprio=False)

    @classmethod
    def reads(cls, params) -> frozenset[str]:
        return frozenset()  # no camera, proprio, instruction or simulator state

    def act(self, obs: Observation) -> np.ndarray:
        return DUMMY_ACTION[None, :].copy()


@dataclass(frozen=True)
class RandomParams:
    chunk_size: int = chunk_size_param(8, help="actions per query")
    scale: float = param(1.0, lo=0.0, hi=1.0, help="actions are uniform in [-scale, scale] (gripper: +-1)")


class RandomActions(Backbone):
    name = "random"
    version = "1.0"
    summary = "uniform random actions, seeded by (run seed, task, init state, step); must fail"
    Params = RandomParams

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=self.params.chunk_size, cameras=(), privileged=False, proprio=False)

    @classmethod
    def reads(cls, params) -> frozenset[str]:
        return frozenset()  # no camera, proprio, instruction or simulator state

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self._context = context

    def act(self, obs: Observation) -> np.ndarray:
        # Keyed by the step, not by a query count: extra queries in one arm must not shift the other draws.
        ctx = self._context
        rng = keyed_generator(ctx.seed, ctx.suite, ctx.task_id, ctx.scene, "random-backbone", obs.step)
        k = self.params.chunk_size
        chunk = rng.uniform(-self.params.scale, self.params.scale, size=(k, 7))
        chunk[:, 6] = np.where(rng.random(k) < 0.5, -1.0, 1.0)
        return chunk
