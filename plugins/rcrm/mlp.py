"""A small NumPy MLP for the optional `neural` and `value` channels, with a trainer and a `.npz` format.

No trained model ships with the harness; this is the interface a learned failure predictor or state-value estimate
plugs into, and the format `--guard-opt neural=FILE.npz` / `value=FILE.npz` loads:

    W0, b0, W1, b1, ...   weights (tanh between layers)
    output                "sigmoid" (a probability: the neural channel's failure predictor) or "linear" (a value)
    inputs                the input layout it was trained on: "features" (neural) or "next_state" (value)

A third party can instead pass `module:factory`; `factory()` returns any object with `inputs` and
`__call__(x: (n, d) array) -> (n,) array`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from harness.errors import UsageError

INPUTS = ("features", "next_state")


class ScoreModel(Protocol):
    inputs: str

    def __call__(self, x: np.ndarray) -> np.ndarray: ...


@dataclass
class NumpyMLP:
    weights: list[tuple[np.ndarray, np.ndarray]]
    output: str = "sigmoid"
    inputs: str = "features"

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float64)
        for i, (w, b) in enumerate(self.weights):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = np.tanh(h)
        out = h[:, 0]
        if self.output == "sigmoid":
            out = 1.0 / (1.0 + np.exp(-np.clip(out, -50, 50)))
        return out

    def save(self, path: str | Path) -> None:
        arrays: dict[str, Any] = {"output": np.array(self.output), "inputs": np.array(self.inputs)}
        for i, (w, b) in enumerate(self.weights):
            arrays[f"W{i}"] = w
            arrays[f"b{i}"] = b
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    @staticmethod
    def load(path: str | Path) -> "NumpyMLP":
        with np.load(path, allow_pickle=False) as z:
            n = sum(1 for k in z.files if k.startswith("W"))
            weights = [(np.array(z[f"W{i}"], dtype=np.float64), np.array(z[f"b{i}"], dtype=np.float64)) for i in range(n)]
            return NumpyMLP(weights, str(z["output"]), str(z["inputs"]))


def fit_mlp(
    x: np.ndarray,
    y: np.ndarray,
    rng: np.random.Generator,
    *,
    hidden: int = 16,
    output: str = "sigmoid",
    inputs: str = "features",
    epochs: int = 500,
    lr: float = 0.5,
) -> NumpyMLP:
    """Full-batch gradient descent on cross-entropy (sigmoid) or squared error (linear); one hidden layer.
    Inputs are standardised inside the first layer, so the saved model takes raw inputs."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    mu, sd = x.mean(axis=0), x.std(axis=0)
    # A column that never varies in training carries no information: it gets no weight (not a huge one).
    sd = np.where(sd > 1e-8, sd, np.inf)
    xs = (x - mu) / sd
    w0 = rng.normal(0, 1 / np.sqrt(x.shape[1]), size=(x.shape[1], hidden))
    b0 = np.zeros(hidden)
    w1 = rng.normal(0, 1 / np.sqrt(hidden), size=(hidden, 1))
    b1 = np.zeros(1)
    n = len(x)
    for _ in range(epochs):
        h = np.tanh(xs @ w0 + b0)
        z = (h @ w1 + b1)[:, 0]
        pred = 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50))) if output == "sigmoid" else z
        dz = (pred - y) / n  # the same form for cross-entropy-with-sigmoid and for squared error
        gw1 = h.T @ dz[:, None]
        gb1 = dz.sum(keepdims=True)
        dh = dz[:, None] @ w1.T * (1 - h**2)
        gw0 = xs.T @ dh
        gb0 = dh.sum(axis=0)
        w0 -= lr * gw0
        b0 -= lr * gb0
        w1 -= lr * gw1
        b1 -= lr * gb1
    # Fold the standardisation into the first layer.
    w0_raw = w0 / sd[:, None]
    b0_raw = b0 - (mu / sd) @ w0  # mu / inf = 0 for the constant columns
    return NumpyMLP([(w0_raw, b0_raw), (w1, b1)], output=output, inputs=inputs)


def load_model(spec: str, what: str) -> ScoreModel | None:
    """`""` -> None; `path.npz` -> NumpyMLP; `module:factory` -> factory(). Bad specs raise UsageError."""
    if not spec:
        return None
    if spec.endswith(".npz"):
        path = Path(spec)
        if not path.is_file():
            raise UsageError(f"--guard-opt {what}={spec}: no such file (train one with harness.plugins.rcrm.mlp.fit_mlp)")
        try:
            model: Any = NumpyMLP.load(path)
        except (OSError, KeyError, ValueError) as exc:
            raise UsageError(f"--guard-opt {what}={spec}: not an MLP .npz ({exc})") from None
    elif ":" in spec:
        module, _, attr = spec.partition(":")
        try:
            model = getattr(importlib.import_module(module), attr)()
        except (ImportError, AttributeError) as exc:
            raise UsageError(f"--guard-opt {what}={spec}: cannot load ({exc})") from None
    else:
        raise UsageError(f"--guard-opt {what}={spec}: give a .npz file or module:factory")
    if getattr(model, "inputs", None) not in INPUTS:
        raise UsageError(f"--guard-opt {what}={spec}: model.inputs must be one of {', '.join(INPUTS)}")
    return model
