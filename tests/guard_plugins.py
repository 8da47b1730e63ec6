"""Test doubles for the guard tests, loadable as a plugin (`--plugin tests.guard_plugins`).

- `guardtest-reach`: a deterministic backbone (chunks of 8 identical actions computed from the proprio at the
  query): reach down, close the gripper, lift, open. A function of the observation, so a re-query returns the same
  chunk: exactly what a re-querying guard assumes of a backbone.
- `guardtest-blip` and `guardtest-blip-twin`: two stressors with different names, versions, parameters and code
  that deliver the same corruption (the gripper of chosen actions inverted in the loop's query at one step), for
  the test that the guard cannot tell stressors apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, Observation
from harness.interfaces.hookspecs import hookimpl
from harness.interfaces.params import param
from harness.interfaces.stressor import ActionStressor

OFFSETS = ((0, np.array([0.04, 0.0, -0.10]), -1.0), (48, np.array([0.04, 0.0, -0.10]), 1.0),
           (96, np.array([0.04, 0.0, -0.02]), 1.0), (160, np.array([0.04, 0.0, -0.02]), -1.0))


class ReachBackbone(Backbone):
    name = "guardtest-reach"
    version = "1.0"
    summary = "test double: reach, close, lift, open; chunks of 8 from the proprio at the query"

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=8, cameras=(), privileged=False, proprio=True)

    def reset(self, instruction, context) -> None:
        self.start: np.ndarray | None = None

    def act(self, obs: Observation) -> np.ndarray:
        eef = np.asarray(obs.proprio[:3], dtype=np.float64)
        if obs.step == 0 or self.start is None:
            self.start = eef.copy()
        offset, grip = OFFSETS[0][1], OFFSETS[0][2]
        for begin, off, g in OFFSETS:
            if obs.step >= begin:
                offset, grip = off, g
        delta = np.clip((self.start + offset - eef) / 0.05 * 0.3, -0.5, 0.5)
        a = np.concatenate([delta, np.zeros(3), [grip]])
        return np.repeat(np.round(a, 6)[None, :], 8, axis=0)


@dataclass(frozen=True)
class BlipParams:
    at: int = param(16, lo=0, hi=10000, help="query step whose chunk is corrupted")
    idx: tuple[int, ...] = param((2, 3), lo=0, hi=63, help="actions of that chunk whose gripper is inverted")


class Blip(ActionStressor):
    name = "guardtest-blip"
    version = "1.0"
    summary = "test double: inverts the gripper of chosen actions in the loop's query at one step"
    Params = BlipParams
    severities = {i: {} for i in range(6)}

    def action(self, chunk, rng, query):
        out = np.array(chunk, copy=True)
        if query.step == self.params.at and query.number == 0:
            for i in self.params.idx:
                if i < len(out):
                    out[i, 6] = -out[i, 6]
                    self.note("flipped", query.step + i)
        return out


@dataclass(frozen=True)
class TwinParams:
    when: int = param(16, lo=0, hi=10000, help="query step")
    first: int = param(2, lo=0, hi=63, help="first corrupted action")
    count: int = param(2, lo=0, hi=63, help="how many")
    label: str = param("twin", help="unused: only makes the configuration differ")


class BlipTwin(ActionStressor):
    name = "guardtest-blip-twin"
    version = "7.3"
    summary = "test double: the same corruption as guardtest-blip, by other code"
    Params = TwinParams
    severities = {i: {} for i in range(6)}
    default_severity = 5

    # Written to the first stressor interface on purpose (two arguments, `self.query`): published plugins keep
    # working, and give what the same corruption written to the current one gives.
    def action(self, chunk, rng):
        rng.random(3)  # draws something, unlike its twin
        out = np.asarray(chunk, dtype=np.float64).copy()
        if (self.query.step, self.query.number) == (self.params.when, 0):
            sl = slice(self.params.first, self.params.first + self.params.count)
            out[sl, 6] = -1.0 * out[sl, 6]
        return out


@hookimpl
def register_backbones(register) -> None:
    register(ReachBackbone)


@hookimpl
def register_stressors(register) -> None:
    register(Blip)
    register(BlipTwin)
