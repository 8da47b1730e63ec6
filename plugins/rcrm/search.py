"""Search repairs: the seed paper's planner family, at a budget that is counted the same way for every strategy.

A strategy proposes candidate chunks for one flagged query. Its budget has two currencies, both counted exactly:
backbone calls (`requery()`, compute a deployment pays) and reward-center evaluations (`score(chunk)`, each a full
pass of the rule/heuristic/neural/value channels, with V read at the first-order predicted next state). Every
candidate is made admissible before it is scored (the guard never emits what it exists to prevent). The guard then
accepts the lowest-risk candidate only if it lowers rho by at least `risk_threshold` (as for every repair).

- `best-of-n`: n backbone samples, each scored; the backbone's own distribution is the proposal.
- `cem`: the cross-entropy method around the backbone's chunk: a Gaussian over the arm axes, refitted to the elite.
- `beam`: per-step candidates (the received action, the samples' actions at that step), left to right, keeping the
  best `width` prefixes; a prefix is scored as the chunk it starts (the received remainder after it).
- `puct`: a PUCT tree over the same per-step candidates: the prior is the backbone's proposal (a candidate's weight
  falls with its distance from the received action), a leaf's value is minus its score, backed up as a mean.
- `random-shooting`: uniform random arm commands with the received gripper: the naive baseline, no backbone calls.

The score is the pair (risk, -mean centered reward): lower is better.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

STRATEGIES = ("vote", "best-of-n", "cem", "beam", "puct", "random-shooting")


@dataclass
class SearchBudget:
    """What one search may spend; `spent_*` count what it did spend."""

    calls: int
    evals: int
    spent_calls: int = 0
    spent_evals: int = 0

    def can_call(self) -> bool:
        return self.spent_calls < self.calls

    def can_eval(self) -> bool:
        return self.spent_evals < self.evals


@dataclass
class Proposal:
    name: str
    chunk: np.ndarray
    score: tuple[float, float]
    payload: object = None  # what the scorer made of it (the guard's Eval)


@dataclass
class Search:
    """One flagged query: the received chunk, how to sample the backbone and score a chunk, and the budget."""

    received: np.ndarray
    requery: Callable[[], np.ndarray]
    score_fn: Callable[[np.ndarray], tuple[tuple[float, float], object]]
    admissible: Callable[[np.ndarray], np.ndarray]
    budget: SearchBudget
    rng: np.random.Generator
    proposals: list[Proposal] = field(default_factory=list)
    samples: list[np.ndarray] = field(default_factory=list)

    def call(self) -> np.ndarray | None:
        if not self.budget.can_call():
            return None
        self.budget.spent_calls += 1
        s = self.admissible(np.asarray(self.requery(), dtype=np.float64))
        if s.shape == self.received.shape:
            self.samples.append(s)
        return s

    def score(self, name: str, chunk: np.ndarray) -> tuple[float, float] | None:
        if not self.budget.can_eval():
            return None
        self.budget.spent_evals += 1
        safe = self.admissible(chunk)
        sc, payload = self.score_fn(safe)
        self.proposals.append(Proposal(name, safe, sc, payload))
        return sc

    def best(self) -> Proposal | None:
        return min(self.proposals, key=lambda p: p.score) if self.proposals else None


def run_search(strategy: str, s: Search, *, population: int = 8, elite: int = 2, width: int = 2,
               sigma: float = 0.25) -> Proposal | None:
    if strategy == "best-of-n":
        _best_of_n(s)
    elif strategy == "cem":
        _cem(s, population, elite, sigma)
    elif strategy == "beam":
        _beam(s, width)
    elif strategy == "puct":
        _puct(s)
    elif strategy == "random-shooting":
        _random_shooting(s)
    else:
        raise ValueError(f"unknown search strategy {strategy!r}; one of {', '.join(STRATEGIES[1:])}")
    return s.best()


def _best_of_n(s: Search) -> None:
    i = 0
    while s.budget.can_eval():
        sample = s.call()
        if sample is None:
            break
        s.score(f"best-of-n#{i}", sample)
        i += 1


def _random_shooting(s: Search) -> None:
    i = 0
    while s.budget.can_eval():
        c = s.received.copy()
        c[:, :6] = s.rng.uniform(-1, 1, size=(len(c), 6))
        s.score(f"random-shooting#{i}", c)
        i += 1


def _score_each(s: Search, candidates: Iterable[tuple[str, np.ndarray]]
                ) -> list[tuple[tuple[float, float], np.ndarray]]:
    """(score, chunk) of each named candidate, in order, until the budget refuses one (a refusal has no side
    effect, so stopping at the first is the same as trying the rest)."""
    out = []
    for name, c in candidates:
        sc = s.score(name, c)
        if sc is None:
            break
        out.append((sc, c))
    return out


def _cem_sample(s: Search, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    c = s.received.copy()
    c[:, :6] = np.clip(mean + std * s.rng.standard_normal(mean.shape), -1, 1)
    return c


def _with_step(chunk: np.ndarray, i: int, action: np.ndarray) -> np.ndarray:
    c = chunk.copy()
    c[i] = action
    return c


def _cem(s: Search, population: int, elite: int, sigma: float) -> None:
    mean = s.admissible(s.received)[:, :6].copy()
    std = np.full_like(mean, sigma)
    it = 0
    while s.budget.can_eval():
        scored = _score_each(s, ((f"cem#{it}.{j}", _cem_sample(s, mean, std)) for j in range(population)))
        if not scored:
            break
        scored.sort(key=lambda t: t[0])
        top = np.stack([c[:, :6] for _, c in scored[: max(1, min(elite, len(scored)))]])
        mean, std = top.mean(axis=0), np.maximum(top.std(axis=0), 0.02)
        it += 1


def _step_options(s: Search, k: int) -> list[list[np.ndarray]]:
    """Per position: the received action first, then each backbone sample's action there (distinct ones)."""
    while s.call() is not None and len(s.samples) < 3:
        pass
    opts = []
    for i in range(k):
        here = [s.received[i]]
        for smp in s.samples:
            if not any(np.array_equal(smp[i], a) for a in here):
                here.append(smp[i])
        opts.append(here)
    return opts


def _beam(s: Search, width: int) -> None:
    k = len(s.received)
    opts = _step_options(s, k)
    beams: list[tuple[tuple[float, float], np.ndarray]] = [((math.inf, 0.0), s.received.copy())]
    for i in range(k):
        grown = _score_each(s, ((f"beam#{i}.{j}", _with_step(chunk, i, a))
                                for _, chunk in beams for j, a in enumerate(opts[i])))
        if not grown:
            return
        beams = sorted(grown, key=lambda t: t[0])[:width]


def _puct(s: Search, c_puct: float = 1.0) -> None:
    k = len(s.received)
    opts = _step_options(s, k)
    priors = []
    for i in range(k):
        d = np.array([np.linalg.norm(a[:6] - s.received[i, :6]) for a in opts[i]])
        w = np.exp(-(d**2) / 0.1)
        priors.append(w / w.sum())
    visits: dict[tuple[int, ...], np.ndarray] = {}
    values: dict[tuple[int, ...], np.ndarray] = {}
    sim = 0
    while s.budget.can_eval():
        path: tuple[int, ...] = ()
        chunk = s.received.copy()
        for i in range(k):
            n = visits.setdefault(path, np.zeros(len(opts[i])))
            q = values.setdefault(path, np.zeros(len(opts[i])))
            mean_q = np.where(n > 0, q / np.maximum(n, 1), 0.0)
            u = mean_q + c_puct * priors[i] * math.sqrt(n.sum() + 1) / (1 + n)
            j = int(np.argmax(u))
            chunk[i] = opts[i][j]
            path = path + (j,)
            if n[j] == 0:
                break  # expand one new node per simulation, score the chunk it makes
        sc = s.score(f"puct#{sim}", chunk)
        if sc is None:
            break
        leaf_value = -(sc[0] * 10.0 + sc[1])  # risk dominates; the centered reward breaks ties
        node: tuple[int, ...] = ()
        for j in path:
            visits[node][j] += 1
            values[node][j] += leaf_value
            node = node + (j,)
        sim += 1
