"""Paired statistics on aligned arrays: Wilson intervals, exact McNemar, a task-stratified paired bootstrap, Holm,
Tango's score interval and the three-way non-inferiority verdict.

The data shape is the API. One comparison is three aligned 1-D arrays of the same length, one entry per pair
(one (task, init state, seed, stress) episode run in both arms):

    unguarded = [1, 0, 1, ...]   # success of the unguarded arm
    guarded   = [1, 1, 1, ...]   # success of the guarded arm, same pair at the same index
    strata    = [0, 0, 3, ...]   # the task of the pair: the bootstrap resamples init states within each task

`align_pairs` builds them from two {pair key: success} mappings and raises `UnpairedError` for a key present in one
arm only: a missing partner is an error, never a dropped row. Every function that draws random numbers takes an
explicit `numpy.random.Generator`; nothing touches NumPy's global stream.

What comes from scipy and what is written here:
- Wilson intervals: `scipy.stats.binomtest(...).proportion_ci(method="wilson")`.
- Exact McNemar: `scipy.stats.binomtest` on the discordant pairs (b guarded-only successes out of b + c).
- Bootstrap: `scipy.stats.bootstrap`, BCa and percentile from one set of resamples. It has no `strata` argument,
  but it resamples every sample of a multi-sample statistic independently (`paired=False`), and its BCa
  acceleration is the multi-sample jackknife of Efron & Tibshirani (1993) eq. 15.36. So each task is passed as
  its own sample of per-pair differences (g - u): resampling a difference resamples both arms with one index, and
  resampling each task's sample independently is exactly the stratified bootstrap. The statistic weights each
  task's mean by its share of the pairs (fixed weights), which equals the overall mean difference on every
  resample. A task with a single pair cannot vary under resampling (and scipy refuses one-observation samples),
  so it enters the statistic as a constant.
- Holm's step-down adjustment: written here (scipy has only Benjamini-Hochberg/Yekutieli).
- Tango's score interval for the paired difference: written here (closed-form constrained MLE, roots by brentq);
  it, not the bootstrap, decides non-inferiority, because it stays valid with few or no discordant pairs.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

DEFAULT_CONFIDENCE = 0.95
DEFAULT_RESAMPLES = 10_000
DEFAULT_MARGIN = 0.02


def _scipy_stats() -> Any:
    # SciPy is imported on first use, not with this module: every command's parser reads DEFAULT_MARGIN, and SciPy's
    # import (~1.4 s here) would otherwise delay every run's first episode.
    from scipy import stats

    return stats


def _scipy_optimize() -> Any:
    from scipy import optimize

    return optimize


class UnpairedError(ValueError):
    """A pair key present in one arm and not in the other (or twice in one arm)."""

    def __init__(self, message: str, keys: Sequence[Hashable] = ()) -> None:
        super().__init__(message)
        self.keys = list(keys)


# ---------------------------------------------------------------------------------------------------------------
# One arm


@dataclass(frozen=True)
class Rate:
    """A success rate with its Wilson interval (`rate`, `low`, `high` are None when n = 0)."""

    successes: int
    n: int
    rate: float | None
    low: float | None
    high: float | None
    confidence: float = DEFAULT_CONFIDENCE

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def wilson(successes: int, n: int, confidence: float = DEFAULT_CONFIDENCE) -> Rate:
    """Success rate with the Wilson score interval (no continuity correction)."""
    successes, n = int(successes), int(n)
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got {successes}/{n}")
    _check_confidence(confidence)
    if n == 0:
        return Rate(0, 0, None, None, None, confidence)
    ci = _scipy_stats().binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return Rate(successes, n, successes / n, float(ci.low), float(ci.high), confidence)


# ---------------------------------------------------------------------------------------------------------------
# Pairs


def align_pairs(
    unguarded: Mapping[Hashable, bool],
    guarded: Mapping[Hashable, bool],
    strata: Mapping[Hashable, Hashable],
) -> tuple[list[Hashable], np.ndarray, np.ndarray, np.ndarray]:
    """(keys, unguarded, guarded, strata) aligned by pair key, keys sorted; `UnpairedError` names missing partners."""
    only_u = sorted(set(unguarded) - set(guarded), key=str)
    only_g = sorted(set(guarded) - set(unguarded), key=str)
    if only_u or only_g:
        parts = []
        if only_u:
            parts.append(f"{len(only_u)} unguarded without a guarded partner (first: {only_u[0]})")
        if only_g:
            parts.append(f"{len(only_g)} guarded without an unguarded partner (first: {only_g[0]})")
        raise UnpairedError("; ".join(parts), only_u + only_g)
    keys = sorted(unguarded, key=str)
    missing_stratum = [k for k in keys if k not in strata]
    if missing_stratum:
        raise UnpairedError(f"{len(missing_stratum)} pairs have no stratum (first: {missing_stratum[0]})", missing_stratum)
    u = np.array([bool(unguarded[k]) for k in keys], dtype=bool)
    g = np.array([bool(guarded[k]) for k in keys], dtype=bool)
    s = np.array([strata[k] for k in keys])
    return keys, u, g, s


@dataclass(frozen=True)
class Discordance:
    """The 2x2 table of paired outcomes."""

    pairs: int
    both_succeed: int
    guarded_only: int
    unguarded_only: int
    neither: int

    @property
    def difference(self) -> float | None:
        """Mean paired difference (guarded - unguarded) = (guarded_only - unguarded_only) / pairs."""
        return (self.guarded_only - self.unguarded_only) / self.pairs if self.pairs else None

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "difference": self.difference}


def discordance(unguarded: Any, guarded: Any) -> Discordance:
    u, g = _paired_bool(unguarded, guarded)
    both = int(np.sum(u & g))
    only_g = int(np.sum(g & ~u))
    only_u = int(np.sum(u & ~g))
    return Discordance(len(u), both, only_g, only_u, len(u) - both - only_g - only_u)


@dataclass(frozen=True)
class McNemar:
    """Exact McNemar test: under H0 the b guarded-only successes are Binomial(b + c, 1/2)."""

    guarded_only: int
    unguarded_only: int
    discordant: int
    p_two_sided: float
    p_guarded_better: float  # one-sided, H1: P(guarded only) > P(unguarded only)
    p_guarded_worse: float  # one-sided, H1: P(guarded only) < P(unguarded only)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def mcnemar_exact(guarded_only: int, unguarded_only: int) -> McNemar:
    """Exact (binomial) McNemar test on the discordant counts; p = 1 when there are no discordant pairs."""
    b, c = int(guarded_only), int(unguarded_only)
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got {b}, {c}")
    n = b + c
    if n == 0:
        return McNemar(b, c, 0, 1.0, 1.0, 1.0)
    two = _scipy_stats().binomtest(b, n, 0.5, alternative="two-sided").pvalue
    greater = _scipy_stats().binomtest(b, n, 0.5, alternative="greater").pvalue
    less = _scipy_stats().binomtest(b, n, 0.5, alternative="less").pvalue
    return McNemar(b, c, n, float(two), float(greater), float(less))


# ---------------------------------------------------------------------------------------------------------------
# Paired bootstrap, stratified by task


@dataclass(frozen=True)
class Interval:
    low: float
    high: float

    def as_list(self) -> list[float]:
        return [self.low, self.high]


@dataclass(frozen=True)
class PairedBootstrap:
    """Bootstrap of the mean paired difference (guarded - unguarded), resampled within strata.

    `bca` is None when BCa is undefined (the observed difference lies outside the bootstrap distribution's
    interior, e.g. a single discordant pair); `method` is "bootstrap", or "degenerate" when no resample can
    differ from the data (every stratum's differences constant), in which case both intervals are the point.
    """

    difference: float
    percentile: Interval
    bca: Interval | None
    confidence: float
    n_resamples: int
    pairs: int
    strata: int
    method: str

    @property
    def preferred(self) -> Interval:
        """BCa where defined, else percentile: the interval that verdicts use."""
        return self.bca if self.bca is not None else self.percentile

    @property
    def preferred_name(self) -> str:
        if self.method == "degenerate":
            return "degenerate"
        return "BCa" if self.bca is not None else "percentile"

    def as_dict(self) -> dict[str, Any]:
        return {
            "difference": self.difference,
            "percentile": self.percentile.as_list(),
            "bca": None if self.bca is None else self.bca.as_list(),
            "interval": self.preferred.as_list(),
            "interval_method": self.preferred_name,
            "confidence": self.confidence,
            "n_resamples": self.n_resamples,
            "pairs": self.pairs,
            "strata": self.strata,
            "method": self.method,
        }


def stratified_samples(unguarded: Any, guarded: Any, strata: Any) -> tuple[list[np.ndarray], list[Hashable]]:
    """Per-stratum arrays of paired differences (g - u), strata in sorted order."""
    u, g = _paired_bool(unguarded, guarded)
    s = np.asarray(strata)
    if s.shape != u.shape:
        raise ValueError(f"strata has shape {s.shape}; the arms have {u.shape}")
    diff = g.astype(np.float64) - u.astype(np.float64)
    labels = sorted(set(s.tolist()), key=str)
    return [diff[s == label] for label in labels], labels


def paired_bootstrap(
    unguarded: Any,
    guarded: Any,
    strata: Any,
    rng: np.random.Generator,
    *,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
) -> PairedBootstrap:
    """Percentile and BCa intervals for mean(guarded - unguarded), resampling pairs within each stratum."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    _check_confidence(confidence)
    samples, _labels = stratified_samples(unguarded, guarded, strata)
    total = sum(len(x) for x in samples)
    if total == 0:
        raise ValueError("no pairs")
    weights = [len(x) / total for x in samples]
    varying = [(w, x) for w, x in zip(weights, samples) if len(x) >= 2]
    constant = sum(w * float(x.mean()) for w, x in zip(weights, samples) if len(x) < 2)
    theta = sum(w * float(x.mean()) for w, x in zip(weights, samples))
    if all(np.all(x == x[0]) for _, x in varying):
        point = Interval(theta, theta)
        return PairedBootstrap(theta, point, point, confidence, n_resamples, total, len(samples), "degenerate")
    ws = [w for w, _ in varying]

    def statistic(*xs: np.ndarray, axis: int = -1) -> np.ndarray:
        return constant + sum(w * np.mean(x, axis=axis) for w, x in zip(ws, xs))

    data = tuple(x for _, x in varying)
    with warnings.catch_warnings():
        # BCa is NaN (with a warning) when the observed value sits at the edge of the bootstrap distribution;
        # that case is reported as `bca=None`, so the warning adds nothing.
        warnings.simplefilter("ignore", category=_scipy_stats().DegenerateDataWarning)
        warnings.simplefilter("ignore", category=RuntimeWarning)
        bca = _scipy_stats().bootstrap(data, statistic, n_resamples=n_resamples, vectorized=True, paired=False,
                            confidence_level=confidence, method="BCa", rng=rng)
        pct = _scipy_stats().bootstrap(data, statistic, n_resamples=0, vectorized=True, paired=False,
                            confidence_level=confidence, method="percentile", bootstrap_result=bca, rng=rng)
    b_lo, b_hi = float(bca.confidence_interval.low), float(bca.confidence_interval.high)
    bca_interval = Interval(b_lo, b_hi) if math.isfinite(b_lo) and math.isfinite(b_hi) else None
    pct_interval = Interval(float(pct.confidence_interval.low), float(pct.confidence_interval.high))
    return PairedBootstrap(theta, pct_interval, bca_interval, confidence, n_resamples, total, len(samples), "bootstrap")


# ---------------------------------------------------------------------------------------------------------------
# Several comparisons


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p values, in the input order (controls the family-wise error rate)."""
    p = np.asarray(pvalues, dtype=np.float64)
    if p.ndim != 1:
        raise ValueError("pvalues must be one-dimensional")
    if np.any(~np.isfinite(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError(f"p values must be in [0, 1], got {p.tolist()}")
    m = len(p)
    if m == 0:
        return []
    order = np.argsort(p, kind="stable")
    scaled = (m - np.arange(m)) * p[order]
    adjusted_sorted = np.minimum(1.0, np.maximum.accumulate(scaled))
    out = np.empty(m)
    out[order] = adjusted_sorted
    return out.tolist()


# ---------------------------------------------------------------------------------------------------------------
# Tango's score interval for a paired difference of proportions, and the non-inferiority verdict
#
# Why a score interval and not the bootstrap: the bootstrap resamples the observed differences, so with no
# discordant pair every resample equals the data and the interval collapses to a point; a short run whose arms agree
# would "prove" non-inferiority by being short. The score interval inverts a test whose variance comes from the
# constrained maximum-likelihood fit under each hypothesised difference, so it stays wide when the discordant cells
# are empty: 100 agreeing pairs give a lower bound of -3.7 points, 200 of -1.9 (Tango 1998, Stat Med 17:891).


def tango_statistic(guarded_only: Any, unguarded_only: Any, pairs: Any, delta: Any) -> np.ndarray:
    """Tango's score statistic for H0: P(guarded only) - P(unguarded only) = delta; vectorised, decreasing in delta.

    With b guarded-only and c unguarded-only pairs of n, and q the constrained MLE of P(unguarded only) under H0:
    T = (b - c - n delta) / sqrt(n (2 q + delta (1 - delta))), q = (sqrt(B^2 - 4AC) - B) / 2A with A = 2n,
    B = -b - c + (2n - b + c) delta, C = -c delta (1 - delta). Counts may be real (scaled tables for power).
    """
    b = np.asarray(guarded_only, dtype=np.float64)
    c = np.asarray(unguarded_only, dtype=np.float64)
    n = np.asarray(pairs, dtype=np.float64)
    d = np.asarray(delta, dtype=np.float64)
    a_ = 2.0 * n
    b_ = -b - c + (2.0 * n - b + c) * d
    c_ = -c * d * (1.0 - d)
    q = (np.sqrt(np.maximum(b_ * b_ - 4.0 * a_ * c_, 0.0)) - b_) / (2.0 * a_)
    var = n * (2.0 * q + d * (1.0 - d))
    num = b - c - n * d
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / np.sqrt(np.maximum(var, 0.0))
    # a zero variance is a hypothesis the data rule out completely (or, with a zero numerator, fit exactly)
    return np.where(var > 0, t, np.where(num > 0, np.inf, np.where(num < 0, -np.inf, 0.0)))


def _z(confidence: float) -> float:
    return float(_scipy_stats().norm.ppf(0.5 + confidence / 2.0))


def score_interval(guarded_only: int, unguarded_only: int, pairs: int,
                   confidence: float = DEFAULT_CONFIDENCE) -> Interval:
    """Two-sided Tango score interval for (guarded_only - unguarded_only) / pairs, valid at any discordance.

    Its lower end is a one-sided (1 + confidence) / 2 bound (97.5% for the default), the non-inferiority bound.
    """
    b, c, n = _table(guarded_only, unguarded_only, pairs)
    _check_confidence(confidence)
    z = _z(confidence)
    point = (b - c) / n
    eps = 1e-12

    def stat(delta: float) -> float:
        return float(tango_statistic(b, c, n, delta))

    def bound(lo: float, hi: float, target: float) -> float:
        return float(_scipy_optimize().brentq(lambda x: stat(x) - target, lo, hi, xtol=1e-12))

    # T is decreasing in delta: the lower end is where T = z (below the point), the upper end where T = -z
    lo_edge, hi_edge = -1.0 + eps, 1.0 - eps
    below = min(point, hi_edge)
    above = max(point, lo_edge)
    lower = -1.0 if stat(lo_edge) <= z else bound(lo_edge, below, z)
    upper = 1.0 if stat(hi_edge) >= -z else bound(above, hi_edge, -z)
    return Interval(max(-1.0, lower), min(1.0, upper))


VERDICT_EXIT_CODES = {"shown": 0, "regression": 1, "inconclusive": 3}


@dataclass(frozen=True)
class NonInferiority:
    """The clean-case verdict on (guarded - unguarded) at a margin, from the discordant counts.

    verdict: "shown" when the score interval's lower end (a one-sided 97.5% bound) is above -margin;
    "regression" when the guarded arm is significantly worse (exact McNemar, one-sided, at (1 - confidence) / 2,
    with more unguarded-only pairs) or the point estimate is at or below -margin; else "inconclusive".
    `pairs_needed` (inconclusive only): the smallest run with the same discordance rates (guarded-only and
    unguarded-only pairs per pair) that would show non-inferiority; None when no run size would (the observed
    difference is at or below -margin).
    """

    verdict: str
    margin: float
    lower: float
    upper: float
    difference: float
    pairs: int
    guarded_only: int
    unguarded_only: int
    p_guarded_worse: float
    pairs_needed: int | None
    confidence: float
    interval_method: str = "Tango score"

    @property
    def passes(self) -> bool:
        return self.verdict == "shown"

    @property
    def exit_code(self) -> int:
        return VERDICT_EXIT_CODES[self.verdict]

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "passes": self.passes}


def non_inferiority(guarded_only: int, unguarded_only: int, pairs: int, margin: float = DEFAULT_MARGIN,
                    confidence: float = DEFAULT_CONFIDENCE) -> NonInferiority:
    """Three-way non-inferiority verdict for paired binary outcomes (see `NonInferiority`)."""
    b, c, n = _table(guarded_only, unguarded_only, pairs)
    if not math.isfinite(margin) or not 0 <= margin < 1:
        raise ValueError(f"margin must be a finite number in [0, 1), got {margin}")
    iv = score_interval(b, c, n, confidence)
    diff = (b - c) / n
    p_worse = mcnemar_exact(b, c).p_guarded_worse
    alpha_one_sided = (1.0 - confidence) / 2.0
    if iv.low > -margin:
        verdict = "shown"
    elif (c > b and p_worse < alpha_one_sided) or diff <= -margin:
        verdict = "regression"
    else:
        verdict = "inconclusive"
    needed = pairs_needed(b, c, n, margin, confidence) if verdict == "inconclusive" else None
    return NonInferiority(verdict, margin, iv.low, iv.high, diff, n, b, c, p_worse, needed, confidence)


def non_inferiority_shown(guarded_only: Any, unguarded_only: Any, pairs: Any, margin: float = DEFAULT_MARGIN,
                          confidence: float = DEFAULT_CONFIDENCE) -> np.ndarray:
    """Vectorised "shown" test: lower bound > -margin  <=>  T(-margin) > z, since T decreases in delta."""
    return tango_statistic(guarded_only, unguarded_only, pairs, -margin) > _z(confidence)


def pairs_needed(guarded_only: int, unguarded_only: int, pairs: int, margin: float = DEFAULT_MARGIN,
                 confidence: float = DEFAULT_CONFIDENCE, limit: int = 10**9) -> int | None:
    """Smallest number of pairs that shows non-inferiority at the observed discordance rates; None if none does.

    The table is scaled, not resampled: b/n and c/n stay as observed, so this is the run size at which these very
    rates would be enough (a planning figure, like a power calculation at the observed effect).
    """
    b, c, n = _table(guarded_only, unguarded_only, pairs)
    if (b - c) / n <= -margin:
        return None
    rb, rc = b / n, c / n

    def shown(m: int) -> bool:
        return bool(non_inferiority_shown(rb * m, rc * m, m, margin, confidence))

    if shown(n):
        return n
    hi = n
    while not shown(hi):
        hi *= 2
        if hi > limit:
            return None
    lo = hi // 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if shown(mid):
            hi = mid
        else:
            lo = mid
    return hi


# ---------------------------------------------------------------------------------------------------------------
# helpers


def _paired_bool(unguarded: Any, guarded: Any) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(unguarded)
    g = np.asarray(guarded)
    if u.ndim != 1 or g.ndim != 1:
        raise ValueError("arms must be one-dimensional arrays")
    if u.shape != g.shape:
        raise UnpairedError(f"arms differ in length ({len(u)} unguarded, {len(g)} guarded): every pair needs both")
    for name, arr in (("unguarded", u), ("guarded", g)):
        if arr.size and not np.all((arr == 0) | (arr == 1)):
            raise ValueError(f"{name} must hold successes as 0/1 or booleans")
    return u.astype(bool), g.astype(bool)


def _table(guarded_only: int, unguarded_only: int, pairs: int) -> tuple[int, int, int]:
    b, c, n = int(guarded_only), int(unguarded_only), int(pairs)
    if n < 1:
        raise ValueError(f"need at least one pair, got {n}")
    if b < 0 or c < 0 or b + c > n:
        raise ValueError(f"need 0 <= guarded_only + unguarded_only <= pairs, got {b} + {c} of {n}")
    return b, c, n


def _check_confidence(confidence: float) -> None:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
