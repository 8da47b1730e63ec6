"""Known answers for every statistic in harness.results.stats, statsmodels/scipy references where they implement the same
thing, an independent BCa, seed behaviour, and a coverage simulation of the stratified paired bootstrap."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ndtr, ndtri
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.contingency_tables import mcnemar as sm_mcnemar
from statsmodels.stats.proportion import proportion_confint

from harness.results.stats import (
    Interval,
    UnpairedError,
    align_pairs,
    discordance,
    holm,
    mcnemar_exact,
    non_inferiority,
    non_inferiority_shown,
    paired_bootstrap,
    score_interval,
    tango_statistic,
    wilson,
)

Z = 1.959963984540054


# -- Wilson -------------------------------------------------------------------------------------------------------


def test_wilson_hand_computed():
    # 5/10: centre (0.5 + z^2/20) / (1 + z^2/10) = 0.5; half-width z/(1+z^2/10) * sqrt(0.025 + z^2/400)
    r = wilson(5, 10)
    half = Z / (1 + Z**2 / 10) * math.sqrt(0.025 + Z**2 / 400)
    assert r.rate == 0.5
    assert r.low == pytest.approx(0.5 - half, abs=1e-12) and r.high == pytest.approx(0.5 + half, abs=1e-12)
    assert (round(r.low, 4), round(r.high, 4)) == (0.2366, 0.7634)
    # 0/n: the lower bound is 0 and the upper z^2 / (n + z^2)
    zero = wilson(0, 1)
    assert zero.low == pytest.approx(0.0, abs=1e-12) and zero.high == pytest.approx(Z**2 / (1 + Z**2), rel=1e-9)


@pytest.mark.parametrize("k,n", [(0, 1), (1, 1), (0, 50), (3, 50), (25, 50), (49, 50), (50, 50), (7, 13), (100, 500)])
def test_wilson_matches_statsmodels(k, n):
    lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
    r = wilson(k, n)
    assert r.low == pytest.approx(lo, abs=1e-10) and r.high == pytest.approx(hi, abs=1e-10)


def test_wilson_edge_cases():
    assert wilson(0, 0).rate is None and wilson(0, 0).low is None
    with pytest.raises(ValueError):
        wilson(3, 2)
    with pytest.raises(ValueError):
        wilson(1, 2, confidence=1.0)


# -- discordance and McNemar --------------------------------------------------------------------------------------


def test_discordance_counts():
    u = [1, 1, 0, 0, 1, 0, 0]
    g = [1, 0, 1, 0, 1, 1, 0]
    d = discordance(u, g)
    assert (d.pairs, d.both_succeed, d.guarded_only, d.unguarded_only, d.neither) == (7, 2, 2, 1, 2)
    assert d.difference == pytest.approx((2 - 1) / 7)
    with pytest.raises(UnpairedError):
        discordance([1, 0], [1])
    with pytest.raises(ValueError):
        discordance([2, 0], [1, 0])


def test_mcnemar_hand_computed():
    # b = 0 guarded-only, c = 5 unguarded-only: P(X <= 0 | n=5) = 1/32
    m = mcnemar_exact(0, 5)
    assert m.p_two_sided == pytest.approx(2 / 32)
    assert m.p_guarded_worse == pytest.approx(1 / 32)
    assert m.p_guarded_better == pytest.approx(1.0)
    # b = 3, c = 1: P(X >= 3 | n=4) = 5/16; two-sided doubles the smaller tail
    m = mcnemar_exact(3, 1)
    assert m.p_guarded_better == pytest.approx(5 / 16)
    assert m.p_two_sided == pytest.approx(10 / 16)
    assert m.p_guarded_worse == pytest.approx(15 / 16)
    none = mcnemar_exact(0, 0)
    assert (none.discordant, none.p_two_sided) == (0, 1.0)


@pytest.mark.parametrize("b,c", [(0, 1), (1, 0), (3, 9), (12, 4), (10, 10), (0, 17), (40, 25)])
def test_mcnemar_matches_statsmodels(b, c):
    table = np.array([[30, c], [b, 11]])  # rows: unguarded success/failure; columns: guarded success/failure
    ref = sm_mcnemar(table, exact=True)
    assert mcnemar_exact(b, c).p_two_sided == pytest.approx(ref.pvalue, rel=1e-10)


# -- Holm ---------------------------------------------------------------------------------------------------------


def test_holm_hand_computed():
    # sorted 0.01, 0.03, 0.04 -> 3*0.01, max(0.03, 2*0.03), max(0.06, 1*0.04)
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    assert holm([]) == []
    with pytest.raises(ValueError):
        holm([0.2, 1.5])


def test_holm_matches_statsmodels():
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.random(int(rng.integers(1, 12))) ** 3
        assert holm(p) == pytest.approx(list(multipletests(p, method="holm")[1]), abs=1e-12)


# -- pairing ------------------------------------------------------------------------------------------------------


def test_align_pairs_refuses_a_missing_partner():
    u = {"a": True, "b": False, "c": True}
    g = {"a": True, "b": True}
    with pytest.raises(UnpairedError, match="1 unguarded without a guarded partner") as info:
        align_pairs(u, g, {"a": 0, "b": 0, "c": 1})
    assert info.value.keys == ["c"]
    keys, ua, ga, s = align_pairs({"b": False, "a": True}, {"a": False, "b": True}, {"a": 0, "b": 1})
    assert keys == ["a", "b"] and ua.tolist() == [True, False] and ga.tolist() == [False, True]
    assert s.tolist() == [0, 1]


# -- bootstrap ----------------------------------------------------------------------------------------------------


def test_bootstrap_degenerate_and_rng_required():
    u = np.array([1, 0, 1, 0])
    r = paired_bootstrap(u, u, [0, 0, 1, 1], np.random.default_rng(0))
    assert r.method == "degenerate" and r.percentile == Interval(0.0, 0.0) and r.difference == 0.0
    with pytest.raises(TypeError):
        paired_bootstrap(u, u, [0, 0, 1, 1], 0)  # type: ignore[arg-type]
    with pytest.raises(UnpairedError):
        paired_bootstrap(u, u[:3], [0, 0, 1, 1], np.random.default_rng(0))


def test_bootstrap_enumerable_case():
    # One task, differences (0, 1): resampled means are 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4, so the
    # 95% percentile interval is [0, 1].
    r = paired_bootstrap([0, 0], [0, 1], [7, 7], np.random.default_rng(1), n_resamples=4000)
    assert r.difference == 0.5
    assert (r.percentile.low, r.percentile.high) == (0.0, 1.0)


def test_bootstrap_is_stratified():
    # Task 0 differences (+1, 0), task 1 (-1, 0). Resampled within tasks, the mean is 0.5*m0 + 0.5*m1 with m0 in
    # {0, .5, 1} and m1 in {-1, -.5, 0}: never outside [-0.5, 0.5]. Resampling across tasks could reach +-1.
    u = [0, 0, 1, 0]
    g = [1, 0, 0, 0]
    r = paired_bootstrap(u, g, [0, 0, 1, 1], np.random.default_rng(2), n_resamples=20000)
    assert r.percentile.low == -0.5 and r.percentile.high == 0.5
    assert r.strata == 2 and r.pairs == 4


def test_singleton_task_is_a_constant():
    # Task 9 has one pair (difference +1): it cannot vary under resampling and shifts the statistic by 1/5.
    u = [0, 0, 1, 1, 0]
    g = [1, 0, 1, 0, 1]
    s = [0, 0, 1, 1, 9]
    r = paired_bootstrap(u, g, s, np.random.default_rng(4), n_resamples=5000)
    assert r.difference == pytest.approx(1 / 5)  # differences +1, 0, 0, -1, +1
    # task 0: (+1, 0), task 1: (0, -1), each with weight 2/5: the range is 1/5 + 2/5*[0,1] + 2/5*[-1,0]
    assert r.percentile.low >= 1 / 5 - 2 / 5 - 1e-12 and r.percentile.high <= 1 / 5 + 2 / 5 + 1e-12


def _reference_bca(diffs_by_task: list[np.ndarray], rng: np.random.Generator, B: int, conf: float = 0.95):
    """An independent stratified BCa (Efron & Tibshirani 1993, 14.3 and 15.36), written from the book."""
    n = np.array([len(x) for x in diffs_by_task])
    w = n / n.sum()
    theta = float(sum(wi * x.mean() for wi, x in zip(w, diffs_by_task)))
    boots = np.zeros(B)
    for wi, x in zip(w, diffs_by_task):
        idx = rng.integers(0, len(x), size=(B, len(x)))
        boots += wi * x[idx].mean(axis=1)
    z0 = ndtri(((boots < theta).sum() + (boots <= theta).sum()) / (2 * B))
    num = den = 0.0
    for j, x in enumerate(diffs_by_task):
        jack = np.array([theta - w[j] * x.mean() + w[j] * np.delete(x, i).mean() for i in range(len(x))])
        u = (len(x) - 1) * (jack.mean() - jack)
        num += (u**3).sum() / len(x) ** 3
        den += (u**2).sum() / len(x) ** 2
    a = num / (6 * den**1.5)
    za = ndtri((1 - conf) / 2)
    lo_q = ndtr(z0 + (z0 + za) / (1 - a * (z0 + za)))
    hi_q = ndtr(z0 + (z0 - za) / (1 - a * (z0 - za)))
    return theta, np.quantile(boots, [(1 - conf) / 2, (1 + conf) / 2]), np.quantile(boots, [lo_q, hi_q])


def test_bootstrap_matches_an_independent_stratified_bca():
    rng = np.random.default_rng(11)
    tasks = np.repeat(np.arange(4), 30)
    u = rng.random(120) < np.array([0.3, 0.5, 0.7, 0.9])[tasks]
    g = np.where(u, rng.random(120) > 0.1, rng.random(120) < 0.35)
    ours = paired_bootstrap(u, g, tasks, np.random.default_rng(5), n_resamples=20000)
    diffs = [g[tasks == t].astype(float) - u[tasks == t].astype(float) for t in range(4)]
    theta, pct, bca = _reference_bca(diffs, np.random.default_rng(6), 20000)
    assert ours.difference == pytest.approx(theta)
    # Different random streams: the endpoints agree to Monte Carlo error (~0.005 here), not exactly.
    assert ours.percentile.low == pytest.approx(pct[0], abs=0.012)
    assert ours.percentile.high == pytest.approx(pct[1], abs=0.012)
    assert ours.bca is not None
    assert ours.bca.low == pytest.approx(bca[0], abs=0.012)
    assert ours.bca.high == pytest.approx(bca[1], abs=0.012)


def test_one_seed_repeats_two_seeds_differ():
    rng = np.random.default_rng(8)
    tasks = np.repeat(np.arange(5), 40)
    u = rng.random(200) < 0.6
    g = np.where(u, rng.random(200) > 0.15, rng.random(200) < 0.3)
    a = paired_bootstrap(u, g, tasks, np.random.default_rng(123), n_resamples=2000)
    b = paired_bootstrap(u, g, tasks, np.random.default_rng(123), n_resamples=2000)
    c = paired_bootstrap(u, g, tasks, np.random.default_rng(124), n_resamples=2000)
    assert a == b
    assert (a.bca, a.percentile) != (c.bca, c.percentile)
    assert a.difference == c.difference


def test_bootstrap_does_not_touch_the_global_stream():
    np.random.seed(99)
    before = np.random.random()
    np.random.seed(99)
    paired_bootstrap([0, 1, 0, 1], [1, 1, 0, 0], [0, 0, 1, 1], np.random.default_rng(0), n_resamples=500)
    assert np.random.random() == before


def test_coverage_near_nominal():
    """Coverage simulation: 5 tasks x 50 init states (LIBERO's shape), paired Bernoulli outcomes with a known
    effect: unguarded ~ Bernoulli(p_task); the guard rescues a failure with probability 0.30 and breaks a success
    with probability 0.10, so the true difference is mean_t(0.30 (1 - p_t) - 0.10 p_t) = +6.8 points.

    1,000 simulated runs, 2,000 resamples each. The nominal level is 0.95; the tolerance is +-0.03 (the Monte Carlo
    standard error of a coverage estimate from 1,000 runs is 0.007, and the bootstrap is known to undercover
    slightly at small samples). With this seed: 0.945 BCa, 0.947 percentile. A bootstrap that resampled the two
    arms with independent indices (pairs broken) covers 0.994 here and fails. Takes 10-25 s.
    """
    rng = np.random.default_rng(20261213)
    p = np.array([0.3, 0.5, 0.6, 0.7, 0.8])
    true = float(np.mean(0.30 * (1 - p) - 0.10 * p))
    tasks = np.repeat(np.arange(5), 50)
    sims = 1000
    hit_bca = hit_pct = 0
    for _ in range(sims):
        u = rng.random(250) < p[tasks]
        r = rng.random(250)
        g = np.where(u, r >= 0.10, r < 0.30)
        res = paired_bootstrap(u, g, tasks, rng, n_resamples=2000)
        assert res.bca is not None
        hit_bca += res.bca.low <= true <= res.bca.high
        hit_pct += res.percentile.low <= true <= res.percentile.high
    assert abs(hit_bca / sims - 0.95) <= 0.03, hit_bca / sims
    assert abs(hit_pct / sims - 0.95) <= 0.03, hit_pct / sims


def test_the_interval_shown_covers_with_two_pairs_a_task():
    """`--init 0-1` on 10 tasks: 2 pairs a task. The task-stratified bootstrap resamples each task's two pairs, so
    its variance is half the data's and its BCa interval covers ~0.77 for a nominal 0.95 (a guard campaign showed
    [+50, +70] for 12 won / 0 lost of 20, where Tango's score interval is [+34, +78]). The interval shown to a reader
    must cover: with so few pairs a task it is the score interval. Heterogeneous tasks, effects of +20 to +60 points,
    runs with >= 10 discordant pairs (where the bootstrap used to be shown). 200 runs: Monte Carlo error ~0.015."""
    from harness.results.summary import shown_interval

    rng = np.random.default_rng(20261219)
    tasks = np.repeat(np.arange(10), 2)
    hit = hit_bootstrap = runs = 0
    while runs < 200:
        pu = rng.uniform(0.1, 0.6, 10)
        pg = np.clip(pu + rng.uniform(0.2, 0.6, 10), 0.0, 0.98)
        u = rng.random(20) < pu[tasks]
        g = rng.random(20) < pg[tasks]
        won, lost = int((g & ~u).sum()), int((u & ~g).sum())
        if won + lost < 10:
            continue
        runs += 1
        truth = float(np.mean(pg - pu))
        boot = paired_bootstrap(u, g, tasks, rng, n_resamples=1000).as_dict()
        score = {"interval": score_interval(won, lost, 20).as_list(), "method": "Tango score", "confidence": 0.95}
        shown = shown_interval(boot, score, won + lost, smallest_task=2)
        assert shown["method"] == "Tango score" and "only 2 pair(s)" in shown["reason"]
        lo, hi = shown["interval"]
        hit += lo <= truth <= hi
        blo, bhi = boot["bca"] or boot["percentile"]
        hit_bootstrap += blo <= truth <= bhi
    assert hit / runs >= 0.92, hit / runs
    assert hit_bootstrap / runs < 0.88, "the bootstrap would have been too narrow here (why it is not shown)"
    # with 10 pairs a task the bootstrap's interval is shown again
    assert shown_interval(boot, score, 12, smallest_task=10)["method"] == "BCa bootstrap"


def test_summarize_passes_the_smallest_task_to_the_interval_rule():
    """The rule above, through `summarize` on records: 10 tasks x 2 inits with 12 pairs won is shown Tango's interval
    (a task holds 2 pairs); the same effect on 10 inits a task is shown the BCa bootstrap."""
    from harness.results.summary import summarize
    from tests.report_runs import paired_records

    def shown(inits: range) -> dict:
        recs = paired_records(np.random.default_rng(7), tasks=range(10), inits=inits, p_unguarded=lambda t: 0.3,
                              rescue=0.8, harm=0.0)
        paired = summarize(recs)["conditions"]["none"]["paired"]
        assert paired["mcnemar"]["discordant"] >= 10
        return paired["interval"]

    few = shown(range(2))
    assert few["method"] == "Tango score" and "only 2 pair(s)" in few["reason"]
    assert shown(range(10))["method"] == "BCa bootstrap"


# -- score interval and non-inferiority ---------------------------------------------------------------------------
#
# The grid of the gate's operating range: pair counts, and the guarded-only rate r of a world whose unguarded-only
# rate is r + margin, so that the true difference is exactly -margin (r = 0 is the low-discordance corner: the guard
# never wins a pair and loses 2% of them).
MARGIN = 0.02
GRID_N = (20, 50, 100, 200, 500)
GRID_R = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)


def _tables(n: int) -> tuple[np.ndarray, np.ndarray]:
    b, c = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = b + c <= n
    return b[keep], c[keep]


def _table_probabilities(n: int, pb: float, pc: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every 2x2 table's (b, c) with its exact trinomial probability."""
    from scipy.stats import multinomial

    b, c = _tables(n)
    prob = multinomial.pmf(np.stack([b, c, n - b - c], axis=1), n, [pb, pc, 1 - pb - pc])
    return b, c, prob


def _independent_score(b: int, c: int, n: int, delta: float) -> float:
    """Tango's statistic with the constrained MLE found numerically (no closed form): an independent reference."""
    from scipy.optimize import minimize_scalar

    # cells (p12, p21, rest) with p12 - p21 = delta; maximise the likelihood over p21
    lo, hi = max(0.0, -delta) + 1e-12, min(1.0, (1 - delta) / 2) - 1e-12

    def nll(q: float) -> float:
        p12, p21 = q + delta, q
        rest = 1 - p12 - p21
        return -(b * math.log(max(p12, 1e-300)) + c * math.log(max(p21, 1e-300)) + (n - b - c) * math.log(max(rest, 1e-300)))

    q = minimize_scalar(nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-13}).x
    return (b - c - n * delta) / math.sqrt(n * (2 * q + delta * (1 - delta)))


def test_score_interval_known_values():
    # zero discordance: T = n d / sqrt(n d (1 - d)) at delta = -d, so the bound is z^2 / (n + z^2)
    for n in (1, 20, 100, 200, 1000):
        iv = score_interval(0, 0, n)
        assert iv.low == pytest.approx(-Z**2 / (n + Z**2), abs=1e-9) and iv.high == pytest.approx(-iv.low)
    assert score_interval(0, 0, 100).low == pytest.approx(-0.037, abs=5e-4)  # the numbers
    assert score_interval(0, 0, 200).low == pytest.approx(-0.019, abs=5e-4)
    # the bounds are where the independently computed statistic equals -/+ z
    for b, c, n in ((3, 0, 10), (2, 3, 100), (10, 12, 500), (0, 5, 100), (7, 1, 40)):
        iv = score_interval(b, c, n)
        assert _independent_score(b, c, n, iv.low) == pytest.approx(Z, abs=1e-4), (b, c, n)
        assert _independent_score(b, c, n, iv.high) == pytest.approx(-Z, abs=1e-4), (b, c, n)
        assert iv.low < (b - c) / n < iv.high
    assert score_interval(5, 0, 5).high == 1.0 and score_interval(0, 5, 5).low == -1.0
    with pytest.raises(ValueError):
        score_interval(3, 3, 5)
    with pytest.raises(ValueError):
        score_interval(0, 0, 0)


def test_score_interval_coverage_over_the_grid():
    """Exact coverage (every table, weighted by its probability) of the 95% interval at the true difference -margin.

    Exact enumeration, not simulation: no Monte Carlo error to budget for in the corner where it matters. A table's
    interval covers delta exactly when |T(delta)| < z (T decreases in delta); the known-values test ties that set to
    `score_interval`'s roots.
    """
    worst = []
    for n in GRID_N:
        for r in GRID_R:
            b, c, prob = _table_probabilities(n, r, r + MARGIN)
            coverage = float(np.sum(prob * (np.abs(tango_statistic(b, c, n, -MARGIN)) < Z)))
            expected_discordant = n * (2 * r + MARGIN)
            # never more than two points below nominal; conservative only where so few pairs differ that every
            # possible table's interval holds the truth (discreteness, not the method)
            assert coverage >= 0.93, (n, r, coverage)
            if expected_discordant >= 5:
                assert coverage <= 0.97, (n, r, coverage)
            worst.append(coverage)
    assert min(worst) < 0.95 < max(worst)  # the grid reaches both sides of nominal: it is not a vacuous check


def test_gate_type_one_error_at_the_margin():
    """Simulated runs at a true regression of exactly -margin pass the gate at most 2.5% of the time (+ MC error)."""
    rng = np.random.default_rng(20261215)
    sims = 20_000
    mc = 3 * math.sqrt(0.025 * 0.975 / sims)
    for n in GRID_N:
        for r in GRID_R:
            counts = rng.multinomial(n, [r, r + MARGIN, 1 - 2 * r - MARGIN], size=sims)
            passes = non_inferiority_shown(counts[:, 0], counts[:, 1], n, MARGIN)
            assert passes.mean() <= 0.025 + mc, (n, r, passes.mean())


def test_the_old_bootstrap_gate_failed_that_test():
    """The check above can fail: the degenerate-bootstrap gate it replaces passes far too often at the margin."""
    rng = np.random.default_rng(7)
    n, sims = 100, 4000
    counts = rng.multinomial(n, [0.0, MARGIN, 1 - MARGIN], size=sims)
    # zero-width "interval" when no pair differs: the old gate passed every run with c = 0
    old_passes = counts[:, 1] == 0
    assert old_passes.mean() > 0.1
    assert non_inferiority_shown(counts[:, 0], counts[:, 1], n, MARGIN).mean() <= 0.025


def test_vectorised_gate_agrees_with_the_verdict():
    for n in (6, 50):
        for b, c in zip(*_tables(n)):
            ni = non_inferiority(int(b), int(c), n, MARGIN)
            assert ni.passes == bool(non_inferiority_shown(b, c, n, MARGIN)), (b, c, n)
            assert ni.passes == (ni.lower > -MARGIN)


def test_three_verdicts():
    shown = non_inferiority(0, 0, 200)
    assert shown.verdict == "shown" and shown.exit_code == 0 and shown.pairs_needed is None
    # 100 agreeing pairs: the bound is -3.7 points, so 2 points is not shown, and nothing is refuted
    inc = non_inferiority(0, 0, 100)
    assert inc.verdict == "inconclusive" and inc.exit_code == 3 and inc.lower == pytest.approx(-0.037, abs=5e-4)
    assert inc.pairs_needed == 189  # smallest n with z^2 / (n + z^2) < 0.02
    assert non_inferiority(0, 0, inc.pairs_needed).verdict == "shown"
    assert non_inferiority(0, 0, inc.pairs_needed - 1).verdict == "inconclusive"
    # a significant McNemar with more unguarded-only pairs is a regression even above the margin's point
    reg = non_inferiority(0, 7, 400)
    assert reg.difference > -MARGIN and reg.p_guarded_worse < 0.025 and reg.verdict == "regression"
    assert reg.exit_code == 1
    # a point estimate at the margin is a regression; one discordant pair of six (the case) is one too
    assert non_inferiority(1, 3, 100).verdict == "regression"
    assert non_inferiority(0, 1, 6).verdict == "regression"
    # not significant, above the margin, not shown: inconclusive, with a run size that would show it
    mixed = non_inferiority(2, 3, 100)
    assert mixed.verdict == "inconclusive" and mixed.pairs_needed is not None and mixed.pairs_needed > 100
    scaled = mixed.pairs_needed
    assert bool(non_inferiority_shown(0.02 * scaled, 0.03 * scaled, scaled, MARGIN))
    assert not bool(non_inferiority_shown(0.02 * (scaled - 1), 0.03 * (scaled - 1), scaled - 1, MARGIN))
    with pytest.raises(ValueError):
        non_inferiority(0, 0, 10, margin=-0.1)
