"""Fit the guard's learned channels on labelled transitions, evaluate them on held-out episodes, write a model card.

- failure predictor (the `neural` channel, inputs "features"): an MLP on the failure indicator, then Platt scaling
  fitted on held-out episodes, folded into the MLP's last layer, so the saved `.npz` is the existing format and its
  output is a calibrated probability rho(s, a) of episode failure;
- value channel V(s') (inputs "next_state"): an MLP regression on the centered labels.

Held-out data are whole episodes (a transition's neighbours in the same episode share its outcome: splitting inside
an episode would leak it), split in two: the calibration episodes fit Platt's scaling, the test episodes measure
(metrics on the data a calibration was fitted on would flatter it). Metrics: Brier score and expected calibration error of rho against the held-out failure
rate, the base-rate Brier score to beat, AUC of rho; for V, the pairwise ranking accuracy on held-out transitions of
one context with different labels.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.plugins.rcrm.mlp import NumpyMLP, file_sha256, fit_mlp
from harness.plugins.rcrm.rest.labels import Labelled


def split_episodes(episodes: list[str], heldout: float,
                   rng: np.random.Generator) -> tuple[set[str], set[str], set[str]]:
    """(train, calibration, test) episodes; the held-out share is split evenly between calibration and test."""
    eps = sorted(set(episodes))
    if len(eps) < 3:
        raise ValueError(f"need at least 3 episodes (train, calibration, test), got {len(eps)}")
    n_out = min(len(eps) - 1, max(2, int(round(heldout * len(eps)))))
    order = [eps[i] for i in rng.permutation(len(eps))]
    n_cal = n_out // 2
    return set(order[n_out:]), set(order[:n_cal]), set(order[n_cal:n_out])


def platt(z: np.ndarray, y: np.ndarray, iters: int = 200, weights: np.ndarray | None = None,
          ridge: float = 1.0) -> tuple[float, float]:
    """(a, b) maximising the likelihood of y under sigmoid(a z + b), Platt's smoothed targets, with a ridge pulling
    (a, b) towards the identity (1, 0): Newton's method with a backtracking line search on the penalised loss.

    Why the ridge: the calibration split holds few episodes, and every transition of an episode has the episode's
    label. When the raw logits happen to separate those episodes, the plain likelihood has no maximum and Newton runs
    to a step function (seen: a = -1.5e11 on 9 episodes, which inverted a predictor and tripled its Brier score).
    `weights` (default 1 each) weigh the samples in that loss; `fit_channels` gives each episode a total weight of 1,
    so the ridge's pull is measured against the number of episodes, not of transitions."""
    z = np.asarray(z, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    w = np.ones_like(z) if weights is None else np.asarray(weights, dtype=np.float64)
    pos, neg = np.sum(w * (y > 0.5)), np.sum(w * (y <= 0.5))
    t = np.where(y > 0.5, (pos + 1) / (pos + 2), 1 / (neg + 2))
    prior = np.array([1.0, 0.0])

    def loss(theta: np.ndarray) -> float:
        u = theta[0] * z + theta[1]
        # -[t log p + (1 - t) log(1 - p)], written stably: log(1 + e^u) - t u
        return float(np.sum(w * (np.logaddexp(0.0, u) - t * u)) + 0.5 * ridge * np.sum((theta - prior) ** 2))

    theta = prior.copy()
    current = loss(theta)
    for _ in range(iters):
        p = 1 / (1 + np.exp(-np.clip(theta[0] * z + theta[1], -50, 50)))
        g = np.array([np.sum(w * (p - t) * z), np.sum(w * (p - t))]) + ridge * (theta - prior)
        c = w * p * (1 - p) + 1e-12
        h = np.array([[np.sum(c * z * z), np.sum(c * z)], [np.sum(c * z), np.sum(c)]]) + ridge * np.eye(2)
        step = np.linalg.solve(h, g)
        scale = 1.0
        while scale > 1e-8 and loss(theta - scale * step) > current:
            scale /= 2  # backtrack: never take a step that makes the penalised loss worse
        if scale <= 1e-8:
            break
        theta = theta - scale * step
        current = loss(theta)
        if np.max(np.abs(scale * step)) < 1e-10:
            break
    return float(theta[0]), float(theta[1])


def logit_of(model: NumpyMLP, x: np.ndarray) -> np.ndarray:
    linear = NumpyMLP(model.weights, output="linear", inputs=model.inputs, role=model.role,
                      input_names=model.input_names)
    return linear(x)


def calibrated(model: NumpyMLP, a: float, b: float) -> NumpyMLP:
    """The same MLP with sigmoid(a z + b) as its output: Platt folded into the last layer."""
    w, bias = model.weights[-1]
    return NumpyMLP([*model.weights[:-1], (w * a, bias * a + b)], output="sigmoid", inputs=model.inputs,
                    role=model.role, input_names=model.input_names)


def brier(p: np.ndarray, y: np.ndarray) -> float:
    return float(np.mean((np.asarray(p) - np.asarray(y)) ** 2))


def expected_calibration_error(p: np.ndarray, y: np.ndarray, bins: int = 10) -> float:
    p, y = np.asarray(p, dtype=np.float64), np.asarray(y, dtype=np.float64)
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.digitize(p, edges[1:-1]), 0, bins - 1)
    err = 0.0
    for k in range(bins):
        m = idx == k
        if m.any():
            err += m.mean() * abs(p[m].mean() - y[m].mean())
    return float(err)


def auc(score: np.ndarray, y: np.ndarray) -> float | None:
    """P(score of a positive > score of a negative), ties half: the ranking quality of a failure predictor."""
    score, y = np.asarray(score, dtype=np.float64), np.asarray(y).astype(bool)
    pos, neg = score[y], score[~y]
    if len(pos) == 0 or len(neg) == 0:
        return None
    diff = pos[:, None] - neg[None, :]
    return float(np.mean((diff > 0) + 0.5 * (diff == 0)))


def pairwise_ranking_accuracy(values: np.ndarray, labels: np.ndarray, contexts: list[str]) -> float | None:
    """Of the pairs in one context whose labels differ, the share that V orders as the labels do."""
    values, labels = np.asarray(values, dtype=np.float64), np.asarray(labels, dtype=np.float64)
    right = total = 0
    ctx = np.array(contexts)
    for c in sorted(set(contexts)):
        m = ctx == c
        v, l = values[m], labels[m]
        dl = np.sign(l[:, None] - l[None, :])
        dv = np.sign(v[:, None] - v[None, :])
        mask = np.triu(dl != 0, 1)
        total += int(mask.sum())
        right += int(((dv == dl) & mask).sum())
    return right / total if total else None


@dataclass
class FittedChannels:
    neural: NumpyMLP
    value: NumpyMLP
    card: dict[str, Any]

    def save(self, folder: Path) -> dict[str, Path]:
        folder.mkdir(parents=True, exist_ok=True)
        paths = {"neural": folder / "neural.npz", "value": folder / "value.npz", "card": folder / "model_card.json"}
        self.neural.save(paths["neural"])
        self.value.save(paths["value"])
        # the card names the exact files it describes (a run's manifest carries the digests of the files it loaded)
        self.card["files"] = {name: {"sha256": file_sha256(paths[name]), "role": model.role,
                                     "inputs": model.inputs, "input_dim": len(model.input_names)}
                              for name, model in (("neural", self.neural), ("value", self.value))}
        paths["card"].write_text(json.dumps(self.card, indent=1, sort_keys=True) + "\n")
        return paths


def data_digest(rows: list[Labelled]) -> str:
    h = hashlib.blake2b(digest_size=8)
    for r in rows:
        t = r.transition
        h.update(f"{t.round}|{t.episode}|{t.step}|{t.context}|{int(t.success)}|{r.centered:.9g}".encode())
        h.update(np.ascontiguousarray(t.features, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(t.next_state, dtype=np.float64).tobytes())
    return h.hexdigest()


def fit_channels(rows: list[Labelled], rng: np.random.Generator, *, heldout: float = 0.3, hidden: int = 16,
                 epochs: int = 500, card: dict[str, Any] | None = None) -> FittedChannels:
    """Both channels from labelled transitions, with held-out metrics in the model card."""
    if not rows:
        raise ValueError("no labelled transitions to fit on")
    train_eps, cal_eps, test_eps = split_episodes([r.transition.episode for r in rows], heldout, rng)
    tr = [r for r in rows if r.transition.episode in train_eps]
    ca = [r for r in rows if r.transition.episode in cal_eps]
    te = [r for r in rows if r.transition.episode in test_eps]

    def arrays(part: list[Labelled]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x = np.stack([r.transition.features for r in part])
        s = np.stack([r.transition.next_state for r in part])
        fail = np.array([0.0 if r.transition.success else 1.0 for r in part])
        lab = np.array([r.centered for r in part])
        return x, s, fail, lab

    x_tr, s_tr, f_tr, l_tr = arrays(tr)
    x_ca, _, f_ca, _ = arrays(ca)
    x_te, s_te, f_te, l_te = arrays(te)
    raw = fit_mlp(x_tr, f_tr, rng, hidden=hidden, output="sigmoid", inputs="features", epochs=epochs,
                  role="failure-predictor")
    cal_ids = [r.transition.episode for r in ca]
    per_episode = Counter(cal_ids)
    a, b = platt(logit_of(raw, x_ca), f_ca, weights=np.array([1.0 / per_episode[e] for e in cal_ids]))
    neural = calibrated(raw, a, b)
    value = fit_mlp(s_tr, l_tr, rng, hidden=hidden, output="linear", inputs="next_state", epochs=epochs, lr=0.1,
                    role="value")
    rho = neural(x_te)
    base = float(f_tr.mean())
    metrics = {
        "train_episodes": len(train_eps), "calibration_episodes": len(cal_eps), "test_episodes": len(test_eps),
        "train_transitions": len(tr), "calibration_transitions": len(ca), "test_transitions": len(te),
        "test_failure_rate": float(f_te.mean()),
        "brier": brier(rho, f_te), "brier_base_rate": brier(np.full_like(f_te, base), f_te),
        "ece": expected_calibration_error(rho, f_te), "auc": auc(rho, f_te),
        "brier_uncalibrated": brier(raw(x_te), f_te),
        "platt": [a, b],
        "value_ranking_accuracy": pairwise_ranking_accuracy(value(s_te), l_te,
                                                            [r.transition.context for r in te]),
    }
    doc = {
        "kind": "rcrm-rest-model-card",
        "data_digest": data_digest(rows),
        "rounds": sorted({r.transition.round for r in rows}),
        "metrics": metrics,
        "neural": {"role": "failure-predictor", "inputs": "features",
                   "output": "calibrated P(episode fails | chunk, context)"},
        "value": {"role": "value", "inputs": "next_state", "output": "centered process return"},
        **(card or {}),
    }
    return FittedChannels(neural, value, doc)
