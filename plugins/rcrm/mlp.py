"""A small NumPy MLP for the optional `neural` and `value` channels, with a trainer and a `.npz` format.

No trained model ships with the harness; this is the interface a learned failure predictor or state-value estimate
plugs into, and the format `--guard-opt neural=FILE.npz` / `value=FILE.npz` loads (`rcrm-harness rest` writes it):

    W0, b0, W1, b1, ...   weights (tanh between layers)
    output                "sigmoid" (a probability) or "linear"
    role                  what the model is: "failure-predictor" (the `neural` slot) or "value" (the `value` slot)
    inputs                the input layout it was trained on: "features" or "next_state"
    input_names           the name of every input column, in order (their count is the input dimension)

A file is untrusted input: it loads only when its role is the one the slot expects and its declared inputs agree
with its weights, else a `UsageError` names the fix; the reward center then checks the names against the layout it
feeds (`channels.load_channel_model`). A file without `role` and `input_names` (written before models declared
them) is refused with the command that re-creates it: loading it on trust is how a value model ran as a failure
predictor.

A third party can instead pass `module:factory`; `factory()` returns any object with `inputs` and
`__call__(x: (n, d) array) -> (n,) array`, and may declare `role` and `input_names` (checked when declared).
"""

from __future__ import annotations

import hashlib
import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from harness.errors import UsageError
from harness.plugins.rcrm.features import HEURISTICS, RULES

INPUTS = ("features", "next_state")
# The columns the reward center feeds a model, per input layout (`channels.neural_inputs`, `features.next_states`):
# what a model file declares as its `input_names`.
PROPRIO_NAMES = ("eef_x", "eef_y", "eef_z", "eef_ax", "eef_ay", "eef_az", "finger_l", "finger_r")
LAYOUTS: dict[str, tuple[str, ...]] = {
    "features": (tuple(f"action{j}" for j in range(7)) + tuple(f"proprio_{n}" for n in PROPRIO_NAMES)
                 + HEURISTICS + RULES),
    "next_state": tuple(f"next_{n}" for n in PROPRIO_NAMES),
}


# The slot a model is loaded into (`--guard-opt neural=` / `value=`) and the role its file must declare.
ROLES = {"neural": "failure-predictor", "value": "value"}
RECREATE = "re-create it with `rcrm-harness rest` (or save it with this version's NumpyMLP.save)"


class ScoreModel(Protocol):
    inputs: str

    def __call__(self, x: np.ndarray) -> np.ndarray: ...


def default_role(output: str) -> str:
    """A probability output is a failure predictor's, a linear one a value estimate's."""
    return ROLES["neural"] if output == "sigmoid" else ROLES["value"]


@dataclass
class NumpyMLP:
    weights: list[tuple[np.ndarray, np.ndarray]]
    output: str = "sigmoid"
    inputs: str = "features"
    role: str = ""  # empty: not declared (a file from before roles; `save` writes default_role(output))
    input_names: tuple[str, ...] = field(default=())  # empty: not declared (`save` writes x0, x1, ...)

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
        arrays: dict[str, Any] = {"output": np.array(self.output), "inputs": np.array(self.inputs),
                                  "role": np.array(self.role or default_role(self.output)),
                                  "input_names": np.array(list(self.input_names or generic_names(self.weights, self.inputs)))}
        for i, (w, b) in enumerate(self.weights):
            arrays[f"W{i}"] = w
            arrays[f"b{i}"] = b
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    @staticmethod
    def load(path: str | Path) -> "NumpyMLP":
        """The model in a file; `role` and `input_names` stay empty when the file does not declare them."""
        with np.load(path, allow_pickle=False) as z:
            n = sum(1 for k in z.files if k.startswith("W"))
            weights = [(np.array(z[f"W{i}"], dtype=np.float64), np.array(z[f"b{i}"], dtype=np.float64)) for i in range(n)]
            role = str(z["role"]) if "role" in z.files else ""
            names = tuple(str(x) for x in np.atleast_1d(z["input_names"])) if "input_names" in z.files else ()
            return NumpyMLP(weights, str(z["output"]), str(z["inputs"]), role, names)


def generic_names(weights: list[tuple[np.ndarray, np.ndarray]], inputs: str = "") -> tuple[str, ...]:
    """The names of the layout `inputs` when the first layer takes that many columns, else x0, x1, ..."""
    width = weights[0][0].shape[0] if weights else 0
    layout = LAYOUTS.get(inputs, ())
    return layout if len(layout) == width else tuple(f"x{i}" for i in range(width))


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def model_digests(specs: dict[str, str]) -> dict[str, str | None]:
    """The sha256 of each model file given (None for a `module:factory` model: code, not a file)."""
    return {slot: file_sha256(spec) if spec.endswith(".npz") else None for slot, spec in specs.items() if spec}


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
    role: str = "",
    input_names: tuple[str, ...] = (),
) -> NumpyMLP:
    """Full-batch gradient descent on cross-entropy (sigmoid) or squared error (linear); one hidden layer.
    Inputs are standardised inside the first layer, so the saved model takes raw inputs. `role` defaults to the
    output's (`default_role`); `input_names` to the layout `inputs` names when `x` has its width, else x0, x1, ..."""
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
    weights = [(w0_raw, b0_raw), (w1, b1)]
    return NumpyMLP(weights, output=output, inputs=inputs, role=role or default_role(output),
                    input_names=tuple(input_names) or generic_names(weights, inputs))


def load_model(spec: str, what: str) -> ScoreModel | None:
    """`""` -> None; `path.npz` -> NumpyMLP; `module:factory` -> factory(). `what` is the slot (`neural`,
    `value`): the model must declare that slot's role. Bad specs and files raise UsageError naming the fix."""
    if not spec:
        return None
    flag = f"--guard-opt {what}={spec}"
    if spec.endswith(".npz"):
        path = Path(spec)
        if not path.is_file():
            raise UsageError(f"{flag}: no such file ({RECREATE})")
        try:
            model: Any = NumpyMLP.load(path)
        except (OSError, KeyError, ValueError, IndexError) as exc:
            raise UsageError(f"{flag}: not an MLP .npz ({exc})") from None
        if not model.role or not model.input_names:
            raise UsageError(f"{flag}: the file declares no role or input names (written before model files "
                             f"declared them); {RECREATE}")
        _check_weights(model, flag)
    elif ":" in spec:
        module, _, attr = spec.partition(":")
        try:
            model = getattr(importlib.import_module(module), attr)()
        except (ImportError, AttributeError) as exc:
            raise UsageError(f"{flag}: cannot load ({exc})") from None
    else:
        raise UsageError(f"{flag}: give a .npz file or module:factory")
    if getattr(model, "inputs", None) not in INPUTS:
        raise UsageError(f"{flag}: model.inputs must be one of {', '.join(INPUTS)}")
    role = getattr(model, "role", None)
    expected = ROLES.get(what)
    if role is not None and expected is not None and role != expected:
        other = next((slot for slot, r in ROLES.items() if r == role), None)
        fix = (f"pass it as --guard-opt {other}={spec}" if other else f"its role must be one of "
               f"{', '.join(ROLES.values())}")
        raise UsageError(f"{flag}: this model is a {role!r} model, not a {expected!r} one; {fix}, or give a "
                         f"{expected} model here")
    return model


def _check_weights(model: NumpyMLP, flag: str) -> None:
    """The layers chain, end in one output, are finite, and take as many inputs as the file names."""
    if not model.weights:
        raise UsageError(f"{flag}: the file holds no layers; {RECREATE}")
    width = len(model.input_names)
    for i, (w, b) in enumerate(model.weights):
        if w.ndim != 2 or b.shape != (w.shape[1],) or w.shape[0] != width:
            raise UsageError(f"{flag}: layer {i} takes {w.shape[0] if w.ndim == 2 else '?'} inputs where "
                             f"{width} arrive (the file names {len(model.input_names)} inputs); {RECREATE}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise UsageError(f"{flag}: layer {i} has non-finite weights; {RECREATE}")
        width = w.shape[1]
    if width != 1:
        raise UsageError(f"{flag}: the last layer has {width} outputs, not 1; {RECREATE}")
    if model.output not in ("sigmoid", "linear"):
        raise UsageError(f"{flag}: output {model.output!r} is not sigmoid or linear; {RECREATE}")
