"""`replay`: executes the actions saved by `--save-trajectories`, to audit an episode open loop."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation, chunk_size_param
from harness.errors import UsageError
from harness.interfaces.params import param


@dataclass(frozen=True)
class ReplayParams:
    trajectory: str = param("", help="an .npz written by --save-trajectories (its 'executed' array)")
    chunk_size: int = chunk_size_param(8, help="actions per query")


class Replay(Backbone):
    name = "replay"
    version = "1.0"
    summary = "replays the executed actions of a saved trajectory (--save-trajectories), open loop"
    Params = ReplayParams

    @classmethod
    def check_params(cls, params: ReplayParams) -> None:
        if not params.trajectory:
            raise UsageError("backbone replay needs --backbone-opt trajectory=PATH.npz (written by --save-trajectories)")
        if not os.path.isfile(params.trajectory):
            raise UsageError(f"backbone replay: no trajectory file {params.trajectory}")
        with np.load(params.trajectory) as data:
            if "executed" not in data.files:
                raise UsageError(f"backbone replay: {params.trajectory} has no 'executed' array")

    def load(self) -> None:
        with np.load(self.params.trajectory) as data:
            self.actions = np.asarray(data["executed"], dtype=np.float64)

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=self.params.chunk_size, cameras=(), privileged=False, proprio=False)

    @classmethod
    def reads(cls, params: ReplayParams) -> frozenset[str]:
        return frozenset()  # open loop: the saved actions, whatever it observes

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.cursor = 0

    def act(self, obs: Observation) -> np.ndarray:
        if self.cursor >= len(self.actions):
            raise RuntimeError(f"replay: the trajectory has only {len(self.actions)} actions")
        chunk = self.actions[self.cursor : self.cursor + self.params.chunk_size]
        self.cursor += len(chunk)
        return chunk
