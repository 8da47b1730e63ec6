"""Layers that apply stressors of one channel inside the policy stack.

Each layer hands its stressors a generator keyed by the query (step, number) it serves, so a guard's extra query at
step t (number 1, 2, ...) draws fresh channel noise while the loop's own query (number 0) draws exactly what the
unguarded arm drew at step t.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from harness.backbone import EpisodeContext, Observation
from harness.policy import Layer, Query, ReportingLayer, as_chunk
from stress.base import ActionStressor, InstructionStressor, ObservationStressor, Stressor


class StressLayer(ReportingLayer):
    kind = "stress"

    def __init__(self, inner: Layer, stressors: Sequence[Stressor]) -> None:
        super().__init__(inner)
        self.stressors = list(stressors)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        for s in self.stressors:
            s.begin_episode(context)
        super().reset(instruction, context)

    def report(self) -> list[dict[str, Any]]:
        return [s.report() for s in self.stressors]

    def label(self) -> str:
        return f"{type(self).__name__} {'+'.join(s.name for s in self.stressors)}"


class InstructionStressLayer(StressLayer):
    def reset(self, instruction: str, context: EpisodeContext) -> None:
        for s in self.stressors:
            s.begin_episode(context)
        text = instruction
        for s in self.stressors:
            assert isinstance(s, InstructionStressor)
            text = s.instruction(text, s.rng("instruction"))
        assert self.inner is not None
        self.inner.reset(text, context)


class ObservationStressLayer(StressLayer):
    def act(self, obs: Observation, query: Query) -> np.ndarray:
        for s in self.stressors:
            assert isinstance(s, ObservationStressor)
            s.query = query
            obs = s.observation(obs, s.rng(query.step, query.number))
        return super().act(obs, query)


class ActionStressLayer(StressLayer):
    def act(self, obs: Observation, query: Query) -> np.ndarray:
        chunk = super().act(obs, query)
        for s in self.stressors:
            assert isinstance(s, ActionStressor)
            s.query = query
            chunk = as_chunk(s.action(chunk, s.rng(query.step, query.number)), f"stressor {s.name}")
        return chunk


LAYER_FOR_CHANNEL: dict[str, type[StressLayer]] = {
    "instruction": InstructionStressLayer,
    "observation": ObservationStressLayer,
    "action": ActionStressLayer,
}
