"""The ReST loop's labelling, filtering and fitting (plugins/rcrm/rest/), on hand-made and generated data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.plugins.rcrm.mlp import NumpyMLP, load_model
from harness.plugins.rcrm.rest.filtering import TrajectoryFilter, apply_filter
from harness.plugins.rcrm.rest.fitting import auc, calibrated, expected_calibration_error, fit_channels, logit_of, platt
from harness.plugins.rcrm.rest.labels import label, process_return
from harness.plugins.rcrm.rest.transitions import Transition


def tr(ep: str, step: int, ctx: str, success: bool, to_end: int, *, rnd: int = 0, error: bool = False,
       x: tuple[float, ...] = (0.0,), s: tuple[float, ...] = (0.0,)) -> Transition:
    return Transition(rnd, ep, step, ctx, np.array(x, float), np.array(s, float), to_end, success, error)


def test_centered_labels_use_the_statistics_before_the_update():
    g = 0.5
    rows = label([tr("e2", 0, "A", False, 3), tr("e1", 8, "A", True, 0), tr("e1", 0, "A", True, 1),
                  tr("e1", 4, "B", True, 2)], gamma=g)
    # collection order: (round, episode, step) -> e1@0 (A), e1@4 (B), e1@8 (A), e2@0 (A)
    assert [(r.transition.episode, r.transition.step) for r in rows] == [("e1", 0), ("e1", 4), ("e1", 8), ("e2", 0)]
    assert [r.raw for r in rows] == [0.5, 0.25, 1.0, 0.0]  # gamma ** steps_to_end on success, 0 on failure
    assert [(r.mean_before, r.count_before) for r in rows] == [(0.0, 0), (0.0, 0), (0.5, 1), (0.75, 2)]
    assert [r.centered for r in rows] == [0.5, 0.25, 0.5, -0.75]
    assert process_return(True, 0) == 1.0 and process_return(False, 0) == 0.0
    with pytest.raises(ValueError):
        process_return(True, 2, gamma=0)


def test_the_filter_keeps_exactly_what_it_says():
    ts = ([tr("ok", i, "A", True, 3 - i) for i in range(3)] + [tr("crash", 0, "A", False, 0, error=True)]
          + [tr("short", 0, "A", False, 0)] + [tr("cut", i, "A", False, 1 - i) for i in range(2)]
          + [tr(f"win{k}", 0, "A", True, 0) for k in range(4)] + [tr(f"loss{k}", i, "A", False, 1 - i)
                                                                for k in range(2) for i in range(2)])
    res = apply_filter(ts, TrajectoryFilter(min_decisions=2), complete={"cut": False})
    assert res.dropped["crash"] == "ended in an error" and res.dropped["cut"] == "incomplete decision log"
    assert res.dropped["short"].startswith("1 decision(s)") and all(f"win{k}" in res.dropped for k in range(4))
    assert res.kept_episodes == ["loss0", "loss1", "ok"]
    # balance: with 2 failures kept, a success share of 0.5 keeps 2 successes, the earliest ones
    res = apply_filter(ts, TrajectoryFilter(max_success_share=0.5), complete={"cut": False})
    wins = [e for e in res.kept_episodes if e.startswith("win") or e == "ok"]
    losses = [e for e in res.kept_episodes if e.startswith("loss") or e == "short"]
    assert len(wins) == len(losses) == 3 and "crash" not in res.kept_episodes
    assert TrajectoryFilter().describe() == {"drop_errors": True, "min_decisions": 1, "max_success_share": None}


def _generated(rng: np.random.Generator, episodes: int):
    """Episodes whose failure probability is a known function of a latent x: sigmoid(8 (x - 0.5))."""
    rows = []
    truth = {}
    for e in range(episodes):
        x = rng.uniform()
        p_fail = 1 / (1 + np.exp(-8 * (x - 0.5)))
        success = bool(rng.uniform() >= p_fail)
        truth[f"e{e}"] = p_fail
        for step in range(3):
            feat = (x + rng.normal(0, 0.02), rng.uniform(), rng.uniform())
            state = (1 - x + rng.normal(0, 0.02), rng.uniform())
            rows.append(tr(f"e{e}", step * 8, f"t0|open|b{step}", success, 16 - step * 8, x=feat, s=state))
    return rows, truth


def test_a_failure_predictor_learns_a_known_rule_and_is_calibrated(tmp_path):
    rng = np.random.default_rng(11)
    rows, truth = _generated(rng, 1500)
    fitted = fit_channels(label(rows), np.random.default_rng(3), heldout=0.3, epochs=400)
    m = fitted.card["metrics"]
    assert (m["train_episodes"], m["calibration_episodes"], m["test_episodes"]) == (1050, 225, 225)
    assert m["auc"] > 0.85  # the rule is learnable: the Bayes AUC of this world is about 0.92
    assert m["brier"] < m["brier_base_rate"] - 0.05
    assert m["ece"] < 0.12  # 225 test episodes: the card's ECE carries sampling noise of several points
    # calibration against the truth, on a fresh sample of the same world: rho is the failure probability
    fresh, truth_fresh = _generated(np.random.default_rng(99), 2000)
    x = np.stack([t.features for t in fresh])
    rho = fitted.neural(x)
    p_true = np.array([truth_fresh[t.episode] for t in fresh])
    failed = np.array([0.0 if t.success else 1.0 for t in fresh])
    assert np.mean(np.abs(rho - p_true)) < 0.05
    assert expected_calibration_error(rho, failed) < 0.05
    # V ranks decisions of one context by their centered labels (higher for the states that lead to success)
    assert m["value_ranking_accuracy"] > 0.65
    paths = fitted.save(tmp_path / "model")
    card = json.loads(paths["card"].read_text())
    assert card["data_digest"] == fitted.card["data_digest"] and card["rounds"] == [0]
    # the saved files load as the guard loads them, and give the same probabilities
    neural = load_model(str(paths["neural"]), "neural")
    x = np.array([[0.1, 0.5, 0.5], [0.9, 0.5, 0.5]])
    assert np.allclose(neural(x), fitted.neural(x)) and neural(x)[0] < 0.3 < 0.7 < neural(x)[1]
    assert load_model(str(paths["value"]), "value").inputs == "next_state"


def test_a_predictor_of_nothing_is_not_called_calibrated_when_it_is_not():
    """The check can fail: probabilities pushed to the extremes (no Platt) have a large ECE on the same data."""
    p = np.array([0.01, 0.99] * 50)
    y = np.array([0, 1, 1, 0] * 25)
    assert expected_calibration_error(p, y) > 0.4
    assert auc(p, y) == pytest.approx(0.5)


def test_platt_scaling_is_folded_into_the_saved_network():
    rng = np.random.default_rng(0)
    model = NumpyMLP([(rng.normal(size=(3, 4)), rng.normal(size=4)), (rng.normal(size=(4, 1)), rng.normal(size=1))])
    x = rng.normal(size=(50, 3))
    z = logit_of(model, x)
    y = (rng.uniform(size=50) < 1 / (1 + np.exp(-(0.5 * z - 1)))).astype(float)
    a, b = platt(z, y)
    folded = calibrated(model, a, b)
    assert np.allclose(folded(x), 1 / (1 + np.exp(-(a * z + b))))
    assert 0 < a < 2  # the generating slope was 0.5


def test_platt_stays_finite_and_near_the_identity_when_few_episodes_separate():
    """Nine calibration episodes whose raw logits happen to separate their labels (in reverse): without the ridge
    Newton ran to a = -1.5e11, a step function that inverted the predictor. With it the fit stays bounded and does
    not make the held-out Brier score worse than leaving the logits as they were."""
    rng = np.random.default_rng(3)
    episode_logit = np.array([2.0, 1.5, 1.0, 0.5, -0.5, -1.0, -1.5, -2.0, -2.5])
    episode_fails = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1], dtype=float)  # high logit = success: reversed, separable
    sizes = rng.integers(100, 250, size=9)
    z = np.concatenate([np.full(n, v) + rng.normal(0, 0.05, n) for n, v in zip(sizes, episode_logit)])
    y = np.concatenate([np.full(n, f) for n, f in zip(sizes, episode_fails)])
    weights = np.concatenate([np.full(n, 1.0 / n) for n in sizes])
    a, b = platt(z, y, weights=weights)
    assert np.isfinite([a, b]).all() and abs(a) < 5 and abs(b) < 5
    assert a < 0  # it does learn the reversal, but not as a step function
    p = 1 / (1 + np.exp(-(a * z + b)))
    assert np.all((p > 0.01) & (p < 0.99))
    unweighted = platt(z, y)  # per transition the same data is ~1500 samples: still finite under the ridge
    assert np.isfinite(unweighted).all()
