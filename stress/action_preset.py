"""`--stress action`: the documented action-channel preset, every action fault at once.

The chain, in order: delay -> scale -> bias -> drop -> noise -> burst -> gripper flip, then clipping to [-1, 1].
Each part is the standalone stressor of the same fault with the same random keys, so `--stress action` with only
`burst_p` set gives exactly the realisation of `--stress action-burst` with that `p`.

At the default severity 3 the transient parts (bursts, flips, noise, drops) carry most of the damage: a guard that
re-queries the backbone draws them afresh and can recover. The systematic parts (a small bias, a gain error, from
severity 4 a one-step delay) are the same on every re-query; no re-querying guard repairs them, by design: they measure what the
backbone's own closed loop absorbs.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.params import param
from harness.interfaces.policy import Query
from harness.stress.action import (
    ActionBurst,
    ActionDrop,
    ActionNoise,
    BurstParams,
    DropParams,
    FlipParams,
    GripperFlip,
    NoiseParams,
)
from harness.stress.action_common import ARM_AXES, deliver
from harness.stress.action_systematic import ActionBias, ActionDelay, ActionScale, BiasParams, DelayParams, ScaleParams
from harness.interfaces.stressor import ActionStressor, severity_table


@dataclass(frozen=True)
class ActionPresetParams:
    delay: int = param(0, lo=0, hi=16, help="steps each action arrives late")
    scale: float = param(1.0, lo=0.0, hi=3.0, help="gain on the arm axes (1 = unchanged)")
    bias: float = param(0.0, lo=-1.0, hi=1.0, help="constant added to bias_axes")
    bias_axes: tuple[int, ...] = param((0, 1), lo=0, hi=6, help="axes that get the bias")
    drop_p: float = param(0.0, lo=0.0, hi=1.0, help="probability an action is lost")
    drop_mode: str = param("hold", choices=("hold", "zero"), help="a lost action: hold the last one, or zeros")
    noise_std: float = param(0.0, lo=0.0, hi=1.0, help="Gaussian noise std on the arm axes")
    burst_p: float = param(0.0, lo=0.0, hi=1.0, help="probability a corruption burst starts at a step")
    burst_len: int = param(2, lo=1, hi=16, help="actions a burst replaces by random in-bounds actions")
    flip_p: float = param(0.0, lo=0.0, hi=1.0, help="probability a gripper flip starts at a step")
    flip_len: int = param(4, lo=1, hi=16, help="gripper commands a flip inverts")


class ActionPreset(ActionStressor):
    """Every action-channel fault at once, with documented defaults per severity.

    | severity | delay | scale | bias | drop_p | noise_std | burst_p (len 2) | flip_p (len 4) |
    |---|---|---|---|---|---|---|---|
    | 0 | 0 | 1.0 | 0 | 0 | 0 | 0 | 0 |
    | 1 | 0 | 1.0 | 0 | 0.02 | 0.02 | 0.01 | 0.005 |
    | 2 | 0 | 0.97 | 0.005 | 0.03 | 0.03 | 0.02 | 0.01 |
    | 3 | 0 | 0.95 | 0.01 | 0.05 | 0.05 | 0.04 | 0.02 |
    | 4 | 1 | 0.9 | 0.02 | 0.1 | 0.1 | 0.06 | 0.03 |
    | 5 | 1 | 0.85 | 0.03 | 0.15 | 0.2 | 0.1 | 0.05 |

    Tuned on the privileged `scripted` expert (it re-plans every 8 actions). Measured on LIBERO-Spatial, tasks 0-9 x
    init states 0-9, unguarded: severity 0..5 succeed 100, 86, 71, 33, 4, 0 % (docs/stressors.md). The transient
    parts (noise, bursts, gripper flips, drops) carry the weight; bias, gain and (from severity 4) delay stay low, and
    no re-query repairs them.

    Every column can be overridden (`--stress-opt action.burst_p=0.2`); set the others to their severity-0 values
    to study one fault alone.
    """

    name = "action"
    version = "1.0"
    summary = "action-channel preset: delay, scale, bias, drops, noise, bursts, gripper flips"
    Params = ActionPresetParams
    severities = severity_table(
        delay=(0, 0, 0, 0, 1, 1),
        scale=(1.0, 1.0, 0.97, 0.95, 0.9, 0.85),
        bias=(0.0, 0.0, 0.005, 0.01, 0.02, 0.03),
        drop_p=(0.0, 0.02, 0.03, 0.05, 0.1, 0.15),
        noise_std=(0.0, 0.02, 0.03, 0.05, 0.1, 0.2),
        burst_p=(0.0, 0.01, 0.02, 0.04, 0.06, 0.1),
        flip_p=(0.0, 0.005, 0.01, 0.02, 0.03, 0.05),
    )

    def __init__(self, params: Any, severity: int | None = None, run_seed: int = 0) -> None:
        super().__init__(params, severity=severity, run_seed=run_seed)
        p = params
        parts: list[ActionStressor] = [
            ActionDelay(DelayParams(steps=p.delay), run_seed=run_seed),
            ActionScale(ScaleParams(factor=p.scale, axes=ARM_AXES), run_seed=run_seed),
            ActionBias(BiasParams(bias=p.bias, axes=p.bias_axes), run_seed=run_seed),
            ActionDrop(DropParams(p=p.drop_p, mode=p.drop_mode), run_seed=run_seed),
            ActionNoise(NoiseParams(std=p.noise_std, axes=ARM_AXES), run_seed=run_seed),
            ActionBurst(BurstParams(p=p.burst_p, length=p.burst_len), run_seed=run_seed),
            GripperFlip(FlipParams(p=p.flip_p, length=p.flip_len), run_seed=run_seed),
        ]
        # Parts at their identity values are left out: they would change nothing and cost a draw per step.
        self.parts = [s for s in parts if not s.is_identity()]

    def reset_state(self) -> None:
        if self.context is not None:
            for part in self.parts:
                part.begin_episode(self.context)

    def action(self, chunk: np.ndarray, rng: np.random.Generator, query: Query) -> np.ndarray:
        out = chunk
        for part in self.parts:
            out = part.action(out, rng, query)
        return deliver(np.asarray(chunk, dtype=np.float64), np.asarray(out, dtype=np.float64)) if self.parts else chunk

    def report(self) -> dict[str, Any]:
        out = super().report()
        events: Counter[str] = Counter()
        steps: dict[str, list[int]] = {}
        for part in self.parts:
            rep = part.report()
            events.update(rep["events"])
            for k, v in rep["event_steps"].items():
                steps.setdefault(k, []).extend(v)
        out["events"] = dict(events)
        out["event_steps"] = {k: sorted(v)[:1000] for k, v in steps.items()}
        out["parts"] = [part.name for part in self.parts]
        return out
