"""Layers that apply stressors of one channel inside the policy stack.

    ObservationStress< Guard< ActionStress< InstructionStress< Backbone > > > >

Each layer hands its stressors a generator keyed by where it acts, never by a shared stream:
- the action channel sits between the backbone and the guard, keyed by the query (step, number): a guard's extra
  query at step t (number 1, 2, ...) is a fresh draw of the channel, while the loop's own query (number 0) draws
  exactly what the unguarded arm drew at step t;
- observation stressors corrupt the sensors, which the guard reads too: they sit outside the guard, keyed by the
  step of the reading, so the guard and the backbone see the same corrupted frame and proprio, and a re-query at
  step t reuses step t's reading (a camera takes one frame per step, not one per question asked of it).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.interfaces.policy import EpisodeReports, Layer, Query, ReportingLayer, as_chunk
from harness.interfaces.stressor import ActionStressor, InstructionStressor, ObservationStressor, Stressor
from harness.layers.guard import GuardLayer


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

    def add_report(self, reports: EpisodeReports) -> None:
        reports.stress.extend(self.report())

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
    """Corrupts every observation that goes inward: the query's, and the per-step views a guard gets between
    queries (proprio and robot state, no images; the same draw as a query at that step would get, not counted
    again as an event)."""

    def __init__(self, inner: Layer, stressors: Sequence[Stressor]) -> None:
        super().__init__(inner, stressors)
        self._last: tuple[Observation, Observation] | None = None

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self._last = None
        super().reset(instruction, context)

    def _stressed(self, obs: Observation, counting: bool) -> Observation:
        if self._last is not None and self._last[0] is obs:
            return self._last[1]
        out = obs
        reading = Query(obs.step, 0)  # keyed by the step of the reading, whichever query reads it
        for s in self.stressors:
            assert isinstance(s, ObservationStressor)
            out = s.stress_observation(out, reading, counting=counting)
        self._last = (obs, out)
        return out

    def act(self, obs: Observation, query: Query) -> np.ndarray:
        return super().act(self._stressed(obs, counting=True), query)

    def before_execute(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        return super().before_execute(action, self._stressed(obs, counting=False))

    def observe(self, action: np.ndarray, obs: Observation) -> None:
        super().observe(action, self._stressed(obs, counting=False))


class ActionStressLayer(StressLayer):
    def act(self, obs: Observation, query: Query) -> np.ndarray:
        chunk = super().act(obs, query)
        for s in self.stressors:
            assert isinstance(s, ActionStressor)
            chunk = as_chunk(s.stress_action(chunk, query), f"stressor {s.name}")
        return chunk


LAYER_FOR_CHANNEL: dict[str, type[StressLayer]] = {
    "instruction": InstructionStressLayer,
    "observation": ObservationStressLayer,
    "action": ActionStressLayer,
}


def build_stack(backbone_layer: Layer, stressors: Sequence[Stressor], guard: Any = None) -> tuple[Layer, list[Any]]:
    """The policy stack of one arm, in the order of the module docstring, and the sim stressors (which act on the
    env at reset, not in the stack)."""
    by_channel: dict[str, list[Stressor]] = {}
    for s in stressors:
        by_channel.setdefault(s.channel, []).append(s)
    layer = backbone_layer
    for channel in ("instruction", "action"):
        if by_channel.get(channel):
            layer = LAYER_FOR_CHANNEL[channel](layer, by_channel[channel])
    if guard is not None:
        layer = GuardLayer(layer, guard)
    # Sensors are corrupted before anyone reads them: the guard sees what the backbone sees.
    if by_channel.get("observation"):
        layer = LAYER_FOR_CHANNEL["observation"](layer, by_channel["observation"])
    return layer, by_channel.get("sim", [])
