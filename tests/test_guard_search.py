"""Search repairs (plugins/rcrm/search.py): every strategy respects its budget exactly, proposes only
admissible chunks, finds what its scorer prefers, and runs inside the guard with the same acceptance rule."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from harness.plugins.rcrm.repair import admissible, is_admissible
from harness.plugins.rcrm.search import STRATEGIES, Search, SearchBudget, run_search
from harness.infra.rng import keyed_generator
from tests.guard_helpers import burst, calibration_file, drive, make_guard, smooth  # noqa: F401

SEARCHES = STRATEGIES[1:]
TARGET = np.tile(np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0]), (8, 1))


def _search(calls: int, evals: int, seed: int = 0) -> tuple[Search, Counter]:
    counted: Counter = Counter()
    g = keyed_generator("samples", seed)
    received = np.zeros((8, 7))
    received[:, 6] = -1
    received[2, :6] = [5.0, np.nan, 0, 0, 0, 0]  # a corrupted action: out of bounds and not finite

    def requery() -> np.ndarray:
        counted["calls"] += 1
        c = received.copy()
        c[:, :6] = TARGET + g.normal(0, 0.05, size=(8, 6))
        return c

    def score(chunk: np.ndarray):
        counted["evals"] += 1
        assert is_admissible(chunk, 0.5), "a candidate reached the scorer unrepaired"
        err = float(np.sum((chunk[:, :6] - TARGET) ** 2))
        return (err, 0.0), err

    safe = lambda c: admissible(c, -1.0, 0.5)  # noqa: E731
    return Search(safe(received), requery, score, safe, SearchBudget(calls, evals), keyed_generator("s", seed)), counted


@pytest.mark.parametrize("strategy", SEARCHES)
@pytest.mark.parametrize("calls,evals", [(0, 5), (3, 12), (8, 40)])
def test_every_strategy_respects_its_budget_exactly(strategy, calls, evals):
    s, counted = _search(calls, evals)
    best = run_search(strategy, s)
    assert counted["calls"] == s.budget.spent_calls <= calls
    assert counted["evals"] == s.budget.spent_evals <= evals
    if strategy == "random-shooting":
        assert counted["calls"] == 0  # the naive baseline never asks the backbone
    if strategy in ("random-shooting", "cem", "puct") or (strategy == "best-of-n" and calls >= evals):
        assert counted["evals"] == evals  # these spend their whole evaluation budget
    if best is not None:
        assert is_admissible(best.chunk, 0.5)


@pytest.mark.parametrize("strategy", SEARCHES)
def test_more_budget_finds_chunks_the_scorer_prefers(strategy):
    small, _ = _search(2, 4)
    large, _ = _search(8, 64)
    a, b = run_search(strategy, small), run_search(strategy, large)
    assert b is not None
    if strategy in ("best-of-n", "cem", "random-shooting"):
        # the same seed draws the same first candidates: a larger budget can only find better
        assert a is not None and b.score[0] <= a.score[0] + 1e-12
    if strategy in ("best-of-n", "beam", "puct"):
        # built from the backbone's (good) samples: better than the corrupted chunk received
        base = float(np.sum((admissible(small.received, -1.0, 0.5)[:, :6] - TARGET) ** 2))
        assert b.score[0] < base


def test_unknown_strategy_is_refused():
    s, _ = _search(1, 1)
    with pytest.raises(ValueError, match="unknown search strategy"):
        run_search("mcts-magic", s)


@pytest.mark.parametrize("strategy", SEARCHES)
def test_search_repairs_inside_the_guard_keep_the_rule_and_the_budget(strategy, calibration_file):  # noqa: F811
    g = make_guard(repair=strategy, max_evals=12, max_queries_step=3, log_limit=1000)
    g.load(calibration_file)
    bad = lambda arm, ep: burst(smooth(arm, ep), (ep, arm.step), p=0.4)  # noqa: E731
    rep, executed, calls = drive(g, bad, lambda arm, ep, number: smooth(arm, ep), ep=3, steps=64)
    searched = [d for d in rep["decisions"] if d.get("search")]
    assert searched, "the bursts should be flagged"
    for d in searched:
        assert d["search"]["strategy"] == strategy
        assert d["search"]["evaluations"] <= 12 and d["search"]["backbone_calls"] <= 3
        assert d["search"]["backbone_calls"] == calls[d["step"]]
        if d["accepted"]:
            assert d["rho_before"] - d["rho_after"] >= g.params.risk_threshold - 1e-6
    assert np.all(np.abs(executed) <= 1.0)
    assert rep["reward_center_evaluations"] >= sum(d["search"]["evaluations"] for d in searched)
