"""The reward center: `R_C = alpha*R_rule + beta*R_heuristic + gamma*R_neural + delta*V(s')`, per action.

- `rule`: minus the number of hard checks an action fails (each counts 1, whatever the size of the violation).
- `heuristic`: minus the sum of the heuristic features, each divided by its clean scale (the 95th percentile of
  the feature on the calibration episodes, but never below a physical floor: a deviation smaller than `floor` in
  action units, ~2.5 mm a step, is not evidence of anything) and capped, so one wild axis cannot drown the rest.
  A 0/1 feature (a gripper switch late in a chunk) weighs its surprisal on clean data instead: -ln of how often
  clean actions show it, so a backbone that never switches mid-chunk makes it strong evidence and one that often
  does makes it weak.
  Without calibration there are no scales and the channel is off.
- `neural`: minus a learned failure probability (an optional model, see `mlp.py`).
- `value`: a learned state-value estimate of the predicted next state V(s') (optional model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.errors import UsageError
from harness.plugins.rcrm.features import HEURISTICS, ChunkFeatures, next_states
from harness.plugins.rcrm.mlp import LAYOUTS, RECREATE, ScoreModel, load_model

CHANNELS = ("rule", "heuristic", "neural", "value")
HEUR_CAP = 10.0
# Per heuristic feature: the smallest scale (action units) that counts. late_switch is a 0/1 flag whose scale is
# 1 / surprisal of its clean frequency (see calibration.py); its floor caps its weight at 10.
HEUR_FLOOR = np.array([0.05] * 13 + [0.1])
BINARY = (HEURISTICS.index("late_switch"),)
assert len(HEUR_FLOOR) == len(HEURISTICS)


def neural_inputs(f: ChunkFeatures) -> np.ndarray:
    """The `features` input layout: action (7), proprio (8), heuristic features (14), rule features (5)."""
    k = len(f.actions)
    x = np.hstack([f.actions, np.repeat(f.proprio[None, :], k, axis=0), f.heur, f.rule])
    assert x.shape[1] == len(LAYOUTS["features"]), "mlp.LAYOUTS names every column neural_inputs builds"
    return x


def load_channel_model(spec: str, what: str) -> ScoreModel | None:
    """`mlp.load_model`, then the model's declared input names checked against the layout the reward center feeds
    it (a model trained on other columns, or on a layout of another version, is refused before anything runs)."""
    model = load_model(spec, what)
    names = getattr(model, "input_names", None)
    if model is None or names is None:
        return model  # a module:factory model that declares no names: its author chose the slot
    layout = LAYOUTS[model.inputs]
    if tuple(names) != layout:
        diff = next((i for i, (a, b) in enumerate(zip(names, layout)) if a != b), min(len(names), len(layout)))
        raise UsageError(f"--guard-opt {what}={spec}: the model takes {len(names)} inputs, the reward center feeds "
                         f"{len(layout)} ({model.inputs!r} layout; they first differ at input {diff}: "
                         f"{names[diff] if diff < len(names) else '-'} vs {layout[diff] if diff < len(layout) else '-'}"
                         f"); {RECREATE}")
    return model


@dataclass
class RewardCenter:
    weights: dict[str, float]
    enabled: dict[str, bool]
    heur_scales: np.ndarray | None = None
    neural: ScoreModel | None = None
    value: ScoreModel | None = None

    def active(self) -> list[str]:
        out = []
        for name in CHANNELS:
            if not self.enabled.get(name, False):
                continue
            if name == "heuristic" and self.heur_scales is None:
                continue
            if name == "neural" and self.neural is None:
                continue
            if name == "value" and self.value is None:
                continue
            out.append(name)
        return out

    def channels(self, f: ChunkFeatures) -> dict[str, np.ndarray]:
        k = len(f.actions)
        out: dict[str, np.ndarray] = {}
        for name in self.active():
            if name == "rule":
                out[name] = -(f.rule > 1e-12).sum(axis=1).astype(float)
            elif name == "heuristic":
                assert self.heur_scales is not None
                z = np.minimum(f.heur / np.maximum(self.heur_scales, HEUR_FLOOR), HEUR_CAP)
                z[~f.finite] = HEUR_CAP  # a NaN action is as inconsistent as an action can be
                out[name] = -z.sum(axis=1)
            elif name == "neural":
                assert self.neural is not None
                out[name] = -np.asarray(self._model_input(self.neural, f), dtype=np.float64).reshape(k)
            elif name == "value":
                assert self.value is not None
                out[name] = np.asarray(self._model_input(self.value, f), dtype=np.float64).reshape(k)
        return out

    @staticmethod
    def _model_input(model: ScoreModel, f: ChunkFeatures) -> np.ndarray:
        x = neural_inputs(f) if model.inputs == "features" else next_states(f.actions, f.proprio)
        y = np.asarray(model(x), dtype=np.float64).reshape(-1)
        return np.where(np.isfinite(y), y, 0.0)

    def raw(self, f: ChunkFeatures) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Raw totals per action and the per-channel values they are made of."""
        ch = self.channels(f)
        total = np.zeros(len(f.actions))
        for name, values in ch.items():
            total += self.weights[name] * values
        return total, ch

    def failure_probability(self, f: ChunkFeatures) -> np.ndarray | None:
        """The neural channel's own estimate (used as the risk when there is no calibration)."""
        if self.neural is None or not self.enabled.get("neural"):
            return None
        return np.clip(self._model_input(self.neural, f), 0.0, 1.0)
