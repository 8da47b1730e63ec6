"""A backbone that reads no simulator state and reports whether it was handed any, loaded with
`--plugin tests.sample_probe_plugins`: over it a privileged guard gets the simulator view, the backbone must not."""

from __future__ import annotations

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation
from harness.interfaces.hookspecs import hookimpl
from tests.probe_plugins import reaches_simulator


class Blind(Backbone):
    name = "test-blind"
    version = "1.0"
    summary = "test probe: reads the proprio only, reports whether an observation reached the simulator"

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=4, cameras=(), privileged=False, proprio=True)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.calls = 0
        self.saw_simulator = 0

    def act(self, obs: Observation) -> np.ndarray:
        self.calls += 1
        self.saw_simulator += int(reaches_simulator(obs))
        return np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0], (4, 1))

    def episode_report(self) -> dict:
        return {"calls": self.calls, "saw_simulator": self.saw_simulator}


@hookimpl
def register_backbones(register) -> None:
    register(Blind)
