"""Systematic action-channel faults: constant bias, per-axis scaling, delayed (stale) actions.

They are deterministic and persist for the whole episode, so re-querying the backbone cannot repair them: a guard
that re-queries gets the same bias, the same gain error and the same stale command again. They measure what a
closed-loop backbone absorbs by itself, and what no re-querying guard can fix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.interfaces.params import param
from harness.stress.action_common import StepActionStressor
from harness.interfaces.stressor import severity_table


@dataclass(frozen=True)
class BiasParams:
    bias: float = param(0.05, lo=-1.0, hi=1.0, help="constant added to each chosen axis (action units)")
    axes: tuple[int, ...] = param((0, 1), lo=0, hi=6, help="action axes that get the bias (0-2: x, y, z)")


class ActionBias(StepActionStressor):
    """A constant offset on chosen axes: a miscalibrated actuator or a drifting zero. `bias 0.05` on x is a
    2.5 mm per-step push along +x that a closed-loop policy must keep cancelling. Clipped to [-1, 1].

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | bias | 0 | 0.02 | 0.05 | 0.1 | 0.15 | 0.25 |
    """

    name = "action-bias"
    version = "1.0"
    summary = "constant bias on chosen action axes (not repairable by re-querying)"
    Params = BiasParams
    severities = severity_table(bias=(0.0, 0.02, 0.05, 0.1, 0.15, 0.25))

    def is_identity(self) -> bool:
        return self.params.bias == 0.0 or not self.params.axes

    def transform(self, action, step, number, lookup):
        action[list(self.params.axes)] += self.params.bias
        self.tally("biased", number)
        return action


@dataclass(frozen=True)
class ScaleParams:
    factor: float = param(0.8, lo=0.0, hi=3.0, help="gain applied to each chosen axis (1 = unchanged)")
    axes: tuple[int, ...] = param((0, 1, 2, 3, 4, 5), lo=0, hi=6, help="action axes that are scaled")


class ActionScale(StepActionStressor):
    """Per-axis gain error: weak (factor < 1) or over-eager (factor > 1) actuation. Clipped to [-1, 1].

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | factor | 1 | 0.9 | 0.8 | 0.65 | 0.5 | 0.35 |
    """

    name = "action-scale"
    version = "1.0"
    summary = "per-axis gain error on the action (not repairable by re-querying)"
    Params = ScaleParams
    severities = severity_table(factor=(1.0, 0.9, 0.8, 0.65, 0.5, 0.35))

    def is_identity(self) -> bool:
        return self.params.factor == 1.0 or not self.params.axes

    def transform(self, action, step, number, lookup):
        action[list(self.params.axes)] *= self.params.factor
        self.tally("scaled", number)
        return action


@dataclass(frozen=True)
class DelayParams:
    steps: int = param(1, lo=0, hi=16, help="the action delivered at step s is the one proposed for step s - steps")


class ActionDelay(StepActionStressor):
    """Delayed (stale) actions: the robot executes what the backbone proposed `steps` steps earlier, as with a
    slow link or a controller that lags its commands. Before the first proposal it holds the LIBERO dummy action
    (no motion, gripper open). The history is the loop's own chunks: a guard's re-query sees the same stale tail.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | steps | 0 | 1 | 2 | 3 | 5 | 8 |
    """

    name = "action-delay"
    version = "1.0"
    summary = "each action arrives k steps late (not repairable by re-querying)"
    Params = DelayParams
    severities = severity_table(steps=(0, 1, 2, 3, 5, 8))
    history_of = "proposed"

    def is_identity(self) -> bool:
        return self.params.steps == 0

    def transform(self, action, step, number, lookup):
        self.tally("delayed", number)
        return np.array(lookup(step - self.params.steps), copy=True)
