"""`bench-cam`: a small camera backbone for the throughput benchmark when LeRobot is not installed.

It reads both cameras, as LeRobot's LIBERO policies do (`observation.images.image` and `image2`), and computes an
8-action chunk with a fixed random projection of the downsampled frames: a few milliseconds per query, so the
benchmark measures the harness, not a network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, Observation
from harness.interfaces.hookspecs import hookimpl
from harness.interfaces.params import param


@dataclass(frozen=True)
class BenchParams:
    chunk_size: int = param(8, lo=1, hi=64, help="actions per query")


class BenchCamera(Backbone):
    name = "bench-cam"
    version = "1.0"
    summary = "benchmark backbone: both cameras, a fixed random projection to an 8-action chunk"
    Params = BenchParams

    def load(self) -> None:
        rng = np.random.default_rng(0)
        self._w = rng.standard_normal((2 * 32 * 32 * 3, self.params.chunk_size * 7)) * 1e-3

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=self.params.chunk_size, cameras=("agentview", "robot0_eye_in_hand"))

    def act(self, obs: Observation) -> np.ndarray:
        x = np.concatenate([obs.images[c][::8, ::8].reshape(-1) for c in self.spec().cameras]).astype(np.float64)
        chunk = np.tanh((x / 255.0 - 0.5) @ self._w).reshape(self.params.chunk_size, 7) * 0.5
        chunk[:, 6] = np.sign(chunk[:, 6]) + (chunk[:, 6] == 0)
        return chunk


@hookimpl
def register_backbones(register) -> None:
    register(BenchCamera)
