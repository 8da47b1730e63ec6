"""RCRM-Guard's options (`--guard-opt key=value`) and what each variant switches on.

The variants are the seed paper's ablations plus two baselines:

| variant        | reward center channels        | centering | repair candidates                 |
|----------------|-------------------------------|-----------|-----------------------------------|
| `full`         | rule, heuristic, neural/value | on        | project, plan, vote (re-query)    |
| `no-rule`      | heuristic, neural/value       | on        | plan, vote                        |
| `no-heuristic` | rule, neural/value            | on        | project, plan, vote               |
| `no-center`    | rule, heuristic, neural/value | off       | project, plan, vote               |
| `requery-only` | none (RoboMonkey-style)       | -         | vote at every query, no scoring   |
| `clip-only`    | none                          | -         | per-action clip + gripper snap    |
| `record`       | all (scores, never repairs)   | on        | none; reports calibration rows    |
"""

from __future__ import annotations

from dataclasses import dataclass

from harness.plugins.rcrm.search import STRATEGIES
from harness.interfaces.params import param

VARIANTS = ("full", "no-rule", "no-heuristic", "no-center", "requery-only", "clip-only", "record")
CONTEXT_PARTS = ("task", "phase", "bucket")


@dataclass(frozen=True)
class RcrmParams:
    variant: str = param("full", choices=VARIANTS, help="ablation / baseline (see docs/guard.md)")
    alpha: float = param(1.0, lo=0.0, hi=100.0, help="weight of the rule channel")
    beta: float = param(1.0, lo=0.0, hi=100.0, help="weight of the heuristic channel")
    gamma: float = param(1.0, lo=0.0, hi=100.0, help="weight of the neural channel (when a model is given)")
    delta: float = param(1.0, lo=0.0, hi=100.0, help="weight of the value channel V(s') (when a model is given)")
    neural: str = param("", help="failure predictor: a .npz MLP (harness.plugins.rcrm.mlp) or module:factory")
    value: str = param("", help="state-value estimate: a .npz MLP or module:factory")
    false_alarm: float = param(0.02, lo=0.0001, hi=0.5, help="flag a chunk when its clean p-value is <= this")
    risk_decades: float = param(6.0, lo=0.5, hi=50.0, help="risk 1 = a clean p-value of 10^-risk_decades")
    risk_threshold: float = param(0.1, lo=0.0, hi=1.0, help="least estimated risk reduction that allows a repair")
    max_queries_step: int = param(4, lo=0, hi=32, help="C_max: extra backbone queries at one step")
    max_queries_episode: int = param(64, lo=0, hi=100000, help="C_max: extra backbone queries per episode")
    max_latency_s: float = param(0.0, lo=0.0, hi=1e6, help="C_max: added wall time per episode (0 = no cap; "
                                 "a cap makes decisions depend on machine speed)")
    votes: int = param(2, lo=1, hi=16, help="re-queries per vote round")
    repair: str = param("vote", choices=STRATEGIES, help="how a flagged chunk is repaired: the re-query vote, or a "
                        "search (best-of-n, cem, beam, puct, random-shooting; see plugins/rcrm/search.py)")
    max_evals: int = param(16, lo=1, hi=100000, help="reward-center evaluations one search repair may spend")
    context: tuple[str, ...] = param(("task", "phase"), choices=CONTEXT_PARTS, help="what the context key is made of")
    bucket: int = param(40, lo=1, hi=10000, help="policy steps per step bucket of the context key")
    prior_count: int = param(8, lo=0, hi=1000000, help="weight (in samples) of the calibrated context mean")
    workspace_margin: float = param(0.08, lo=0.0, hi=1.0, help="metres added around the calibrated workspace")
    gripper_min: float = param(0.5, lo=0.0, hi=1.0, help="|gripper| below this is not a valid command")
    gripper_dwell: int = param(8, lo=0, hi=100, help="a reversal this many steps after a switch is implausible")
    log_limit: int = param(24, lo=0, hi=10000, help="decision records kept per episode (the rest are counted)")


@dataclass(frozen=True)
class Switches:
    """What a variant turns on, derived once from `RcrmParams`."""

    rule: bool
    heuristic: bool
    center: bool
    score: bool  # the reward center is computed at all
    project: bool
    plan: bool
    vote: bool
    always_vote: bool
    clip_only: bool
    repair: bool  # False for `record`: score and report, never change an action


def switches(p: RcrmParams) -> Switches:
    v = p.variant
    if v == "requery-only":
        return Switches(False, False, False, False, False, False, True, True, False, True)
    if v == "clip-only":
        return Switches(False, False, False, False, False, False, False, False, True, True)
    return Switches(
        rule=v != "no-rule",
        heuristic=v != "no-heuristic",
        center=v != "no-center",
        score=True,
        project=v != "no-rule",
        plan=True,
        vote=True,
        always_vote=False,
        clip_only=False,
        repair=v != "record",
    )
