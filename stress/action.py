"""Transient action-channel faults: Gaussian noise, corruption bursts, gripper-command flips, dropped actions.

Each is drawn afresh for every (step, query number), so a guard that re-queries the backbone gets a new
realisation: these are the faults a re-querying guard can repair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.interfaces.params import param
from harness.stress.action_common import ARM_AXES, GRIPPER, StepActionStressor
from harness.interfaces.stressor import severity_table


@dataclass(frozen=True)
class NoiseParams:
    std: float = param(0.1, lo=0.0, hi=1.0, help="standard deviation of the noise added to each action (action units)")
    axes: tuple[int, ...] = param(ARM_AXES, lo=0, hi=6, help="action axes that get noise (6 = gripper)")


class ActionNoise(StepActionStressor):
    """Zero-mean Gaussian noise on chosen action axes: jittery actuation or a noisy command link.

    One OSC_POSE action unit is 5 cm (translation) or 0.5 rad (rotation) per step, so `std 0.1` is 5 mm of jitter.
    The result is clipped to [-1, 1] on the axes it changed.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | std | 0 | 0.05 | 0.1 | 0.2 | 0.3 | 0.5 |
    """

    name = "action-noise"
    version = "1.0"
    summary = "Gaussian noise on action axes, fresh per (step, query)"
    Params = NoiseParams
    severities = severity_table(std=(0.0, 0.05, 0.1, 0.2, 0.3, 0.5))

    def is_identity(self) -> bool:
        return self.params.std == 0.0 or not self.params.axes

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        return rng.standard_normal(7)

    def transform(self, action, step, number, lookup):
        axes = list(self.params.axes)
        action[axes] += self.params.std * self.draws(step, number)[axes]
        self.tally("noised", number)
        return action


@dataclass(frozen=True)
class BurstParams:
    p: float = param(0.1, lo=0.0, hi=1.0, help="probability that a burst starts at a step")
    length: int = param(1, lo=1, hi=16, help="consecutive actions a burst replaces")
    scale: float = param(1.0, lo=0.0, hi=1.0, help="the random arm action is uniform in [-scale, scale]")


class ActionBurst(StepActionStressor):
    """Corruption bursts: with probability `p` a burst starts at a step and the next `length` actions are each
    replaced by a random in-bounds action (arm axes uniform in [-scale, scale], gripper -1 or +1 at random): a
    corrupted command packet or a glitching driver.

    With `length 1` a fraction `p` of actions is corrupted; with longer bursts about `1-(1-p)^length`.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | p | 0 | 0.02 | 0.05 | 0.1 | 0.15 | 0.25 |
    """

    name = "action-burst"
    version = "1.0"
    summary = "actions replaced by random in-bounds actions with probability p (bursts)"
    Params = BurstParams
    severities = severity_table(p=(0.0, 0.02, 0.05, 0.1, 0.15, 0.25))

    def is_identity(self) -> bool:
        return self.params.p == 0.0

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        # [trigger u, six arm values in [-1, 1], gripper u]: a fixed layout, whatever the parameters.
        return np.concatenate([rng.random(1), rng.uniform(-1.0, 1.0, 6), rng.random(1)])

    def transform(self, action, step, number, lookup):
        p = self.params
        if not any(self.draws(j, number)[0] < p.p for j in range(step - p.length + 1, step + 1)):
            return action
        d = self.draws(step, number)
        out = np.empty(7)
        out[:6] = p.scale * d[1:7]
        out[GRIPPER] = -1.0 if d[7] < 0.5 else 1.0
        self.tally("corrupted", number, step)
        return out


@dataclass(frozen=True)
class FlipParams:
    p: float = param(0.05, lo=0.0, hi=1.0, help="probability that a flip episode starts at a step")
    length: int = param(4, lo=1, hi=16, help="consecutive gripper commands a flip inverts")


class GripperFlip(StepActionStressor):
    """Gripper-command flips: with probability `p` the gripper command is inverted (open <-> close) for the next
    `length` actions. robosuite's Panda gripper integrates the sign of its command (a quarter of its range per
    step), so a single flipped step barely moves the fingers; four in a row drop most grasps.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | p | 0 | 0.01 | 0.02 | 0.05 | 0.1 | 0.2 |
    """

    name = "gripper-flip"
    version = "1.0"
    summary = "gripper command inverted for a few steps with probability p"
    Params = FlipParams
    severities = severity_table(p=(0.0, 0.01, 0.02, 0.05, 0.1, 0.2))

    def is_identity(self) -> bool:
        return self.params.p == 0.0

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.random())

    def transform(self, action, step, number, lookup):
        p = self.params
        if any(self.draws(j, number) < p.p for j in range(step - p.length + 1, step + 1)) and action[GRIPPER] != 0:
            action[GRIPPER] = -action[GRIPPER]
            self.tally("flipped", number, step)
        return action


@dataclass(frozen=True)
class DropParams:
    p: float = param(0.1, lo=0.0, hi=1.0, help="probability that an action is lost")
    mode: str = param("hold", choices=("hold", "zero"), help="a lost action: hold the last one, or all zeros")


class ActionDrop(StepActionStressor):
    """Dropped actions: with probability `p` an action never arrives. `hold` repeats the last delivered action
    (a controller that keeps its previous command); `zero` sends all zeros (no motion, gripper unchanged: the Panda
    gripper integrates the sign of its command).

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | p | 0 | 0.05 | 0.1 | 0.2 | 0.3 | 0.5 |
    """

    name = "action-drop"
    version = "1.0"
    summary = "actions lost with probability p (hold the last one, or zero)"
    Params = DropParams
    severities = severity_table(p=(0.0, 0.05, 0.1, 0.2, 0.3, 0.5))

    def is_identity(self) -> bool:
        return self.params.p == 0.0

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.random())

    def transform(self, action, step, number, lookup):
        if self.draws(step, number) >= self.params.p:
            return action
        self.tally("dropped", number, step)
        return np.zeros(7) if self.params.mode == "zero" else np.array(lookup(step - 1), copy=True)
