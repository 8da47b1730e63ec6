"""summary.json: counts, intervals and paired statistics per stress condition, computed from the final records.

A script reads the statistics from here without recomputing them:

    conditions[stress_id]["arms"][arm]       successes, episodes, errors, success_rate, wilson, per_task, guard_cost
    conditions[stress_id]["paired"]          pairs, both_succeed, guarded_only, unguarded_only, neither, difference,
                                             per_task, mcnemar (with p_holm), bootstrap, score_interval,
                                             interval (the one a reader is shown, with its method and why),
                                             non_inferiority (verdict shown/regression/inconclusive), error
    conditions[stress_id]["stress"]          label, severity and parts, from the run's `StressCondition`
    conditions[stress_id]["reach"]           status ("reaches", "does not reach", "unknown") and per stressor, from
                                             the records (absent for a condition without stressors)
    sweeps[label]                            [{severity, stress_id}, ...] when a run swept severities
    stats                                    confidence, resamples, margin, bootstrap seed, Holm family

A pair whose partner is missing is an error: the paired entry then carries `error` and the keys in `unpaired`,
and no difference, interval or test (a silently smaller sample would look like a result).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable
from typing import Any, Protocol

from harness.interfaces.reach import reach_from_records
from harness.results.records import EpisodeRecord
from harness.infra.rng import keyed_generator
from harness.results.stats import (
    DEFAULT_CONFIDENCE,
    DEFAULT_MARGIN,
    DEFAULT_RESAMPLES,
    align_pairs,
    discordance,
    holm,
    mcnemar_exact,
    non_inferiority,
    paired_bootstrap,
    score_interval,
    wilson,
)



class StressCondition(Protocol):
    """What the summary asks of a run's stress condition (`harness.pipeline.config.StressCondition` is one): its
    id, and its own description for the entry's `stress`."""

    @property
    def stress_id(self) -> str: ...

    def describe(self) -> dict[str, Any]: ...

SCHEMA_VERSION = 1  # keys were only added since the first version; readers of version 1 keep working
BOOTSTRAP_KEY = "rcrm-harness/summary/paired-bootstrap"
MIN_DISCORDANT_FOR_BOOTSTRAP = 10
# The task-stratified bootstrap resamples each task's pairs; with n pairs a task its variance is (n - 1)/n of the
# data's, so few pairs a task make its intervals too narrow. Measured (10 tasks, heterogeneous effects, >= 10
# discordant pairs, 95% nominal): 2 pairs a task cover 0.77, 5 cover 0.88, 10 cover 0.93; Tango's score interval
# 0.94-0.98 at each (`tests/test_stats.py::test_the_interval_shown_covers_with_two_pairs_a_task`).
MIN_PAIRS_PER_TASK_FOR_BOOTSTRAP = 10
GUARD_COST_FIELDS = ("interventions", "extra_queries", "added_latency_s")


def summarize(
    records: list[EpisodeRecord],
    *,
    stress_conditions: Iterable[StressCondition] = (),
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    margin: float = DEFAULT_MARGIN,
    seed: int = 0,
) -> dict[str, Any]:
    """Per (stress condition, arm) counts and Wilson intervals, per task; paired statistics where both arms exist.

    `records` are the final records (`harness.pipeline.plan.final_records`). The bootstrap of each condition draws from
    `keyed_generator(BOOTSTRAP_KEY, seed, stress_id)`, so the same records always give the same summary.
    `stress_conditions` are the run's (its config's, or its manifest's): they describe themselves in each entry's
    `stress`; a condition id among the records but not among them is described by its id alone.
    """
    known = {c.stress_id: c for c in stress_conditions}
    by_condition: dict[str, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        by_condition[r.stress_id].append(r)
    conditions: dict[str, Any] = {}
    for stress_id, recs in by_condition.items():
        arms = {arm: arm_summary([r for r in recs if r.arm == arm], confidence)
                for arm in sorted({r.arm for r in recs})}
        entry: dict[str, Any] = {"arms": arms, "stress": describe_condition(stress_id, known.get(stress_id))}
        reach = reach_from_records(r.stress for r in recs)
        if reach is not None:  # "does not reach": the condition ran clean episodes under a stress label
            entry["reach"] = reach
        if {"unguarded", "guarded"} <= set(arms):
            rng = keyed_generator(BOOTSTRAP_KEY, seed, stress_id)
            entry["paired"] = paired_summary(recs, rng, n_resamples=n_resamples, confidence=confidence, margin=margin)
        conditions[stress_id] = entry
    family = [sid for sid, e in conditions.items() if e.get("paired", {}).get("mcnemar")]
    for sid, p_adj in zip(family, holm([conditions[s]["paired"]["mcnemar"]["p_two_sided"] for s in family])):
        conditions[sid]["paired"]["mcnemar"]["p_holm"] = p_adj
    return {
        "type": "summary",
        "schema_version": SCHEMA_VERSION,
        "conditions": conditions,
        "sweeps": sweeps(conditions),
        "stats": {
            "confidence": confidence,
            "n_resamples": n_resamples,
            "margin": margin,
            "bootstrap": f"paired, stratified by task; generator keyed by ({BOOTSTRAP_KEY!r}, {seed}, stress_id)",
            "wilson": "Wilson score interval, no continuity correction",
            "mcnemar": "exact binomial test on the discordant pairs",
            "score_interval": "Tango's score interval for a paired difference of proportions (valid at any discordance)",
            "non_inferiority": ("shown: score interval's lower end (one-sided 97.5%) above -margin; regression: exact "
                                "McNemar one-sided p < 2.5% with more unguarded-only pairs, or difference <= -margin; "
                                "else inconclusive"),
            "interval_shown": (f"BCa bootstrap with at least {MIN_DISCORDANT_FOR_BOOTSTRAP} discordant pairs and "
                               f"{MIN_PAIRS_PER_TASK_FOR_BOOTSTRAP} pairs in every task, else the score interval"),
            "holm_family": family,
        },
    }


def arm_summary(records: list[EpisodeRecord], confidence: float = DEFAULT_CONFIDENCE) -> dict[str, Any]:
    per_task: dict[int, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        per_task[r.task_id].append(r)
    out = {
        **_counts(records, confidence),
        "per_task": {str(t): {**_counts(v, confidence), "task_name": v[0].task_name} for t, v in sorted(per_task.items())},
        "policy_queries_mean": _mean([r.policy_queries for r in records]),
        "backbone_queries_mean": _mean([r.backbone_queries for r in records]),
        # backbone_queries counts backbone calls (compute paid); channel re-draws cost no backbone call.
        "backbone_calls_mean": _mean([r.backbone_queries for r in records]),
        "channel_redraws_mean": _mean([r.channel_redraws for r in records]),
        "out_of_bounds_actions": sum(r.out_of_bounds_actions for r in records),
        "episodes_out_of_bounds": sum(r.out_of_bounds_actions > 0 for r in records),
        "steps_mean": _mean([r.steps for r in records]),
        "wall_s_mean": _mean([r.wall_s for r in records]),
        "privileged": any(r.privileged for r in records),
        "guards": sorted({r.guard for r in records if r.guard}),
    }
    cost = guard_cost(records)
    if cost is not None:
        out["guard_cost"] = cost
    return out


def guard_cost(records: list[EpisodeRecord]) -> dict[str, Any] | None:
    """Interventions, extra queries and added latency from the records' guard reports (None without reports)."""
    reports = [r.guard_report for r in records if isinstance(r.guard_report, dict)]
    if not reports:
        return None
    out: dict[str, Any] = {"episodes_with_report": len(reports)}
    for name in GUARD_COST_FIELDS:
        values = [float(rep[name]) for rep in reports if isinstance(rep.get(name), (int, float))
                  and not isinstance(rep.get(name), bool)]
        out[name] = {
            "reported": len(values),
            "total": sum(values) if values else None,
            "mean": _mean(values),
            "max": max(values) if values else None,
            "episodes_nonzero": sum(v > 0 for v in values),
        }
    errors = [rep["report_error"] for rep in reports if rep.get("report_error")]
    if errors:
        out["report_errors"] = len(errors)
    return out


def paired_summary(
    records: list[EpisodeRecord],
    rng: Any,
    *,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    margin: float = DEFAULT_MARGIN,
) -> dict[str, Any]:
    """The paired entry of one condition. Raises nothing: a missing partner becomes `error` with no statistics."""
    out = paired_counts(records)
    if out["unpaired"] or out.get("error"):
        return out
    u_map = {r.pair_key: r.success for r in records if r.arm == "unguarded"}
    g_map = {r.pair_key: r.success for r in records if r.arm == "guarded"}
    tasks = {r.pair_key: r.task_id for r in records}
    _keys, u, g, strata = align_pairs(u_map, g_map, tasks)
    per_task = {}
    for t in sorted(set(strata.tolist())):
        mask = strata == t
        per_task[str(t)] = discordance(u[mask], g[mask]).as_dict()
    d = discordance(u, g)
    boot = paired_bootstrap(u, g, strata, rng, n_resamples=n_resamples, confidence=confidence)
    out["per_task"] = per_task
    out["mcnemar"] = mcnemar_exact(d.guarded_only, d.unguarded_only).as_dict()
    out["bootstrap"] = boot.as_dict()
    score = score_interval(d.guarded_only, d.unguarded_only, d.pairs, confidence)
    out["score_interval"] = {"interval": score.as_list(), "method": "Tango score", "confidence": confidence}
    out["interval"] = shown_interval(out["bootstrap"], out["score_interval"], d.guarded_only + d.unguarded_only,
                                     min(Counter(strata.tolist()).values()))
    # The verdict is always the score test's: a bootstrap of few discordant pairs cannot decide anything.
    out["non_inferiority"] = non_inferiority(d.guarded_only, d.unguarded_only, d.pairs, margin, confidence).as_dict()
    g_recs = [r for r in records if r.arm == "guarded"]
    u_recs = [r for r in records if r.arm == "unguarded"]
    out["cost"] = {
        "backbone_queries_per_episode": _diff(_mean([r.backbone_queries for r in g_recs]),
                                              _mean([r.backbone_queries for r in u_recs])),
        "channel_redraws_per_episode": _diff(_mean([r.channel_redraws for r in g_recs]),
                                             _mean([r.channel_redraws for r in u_recs])),
        "wall_s_per_episode": _diff(_mean([r.wall_s for r in g_recs]), _mean([r.wall_s for r in u_recs])),
    }
    return out


def shown_interval(bootstrap: dict[str, Any], score: dict[str, Any], discordant: int,
                   smallest_task: int) -> dict[str, Any]:
    """The interval a reader is shown for the paired difference: the bootstrap's BCa where it is valid, else the score
    interval, with the reason.

    The stratified bootstrap describes a stressed effect well when there is something to resample; with no discordant
    pair every resample equals the data (a zero-width interval), with only a handful its intervals are too narrow
    (they cannot reach beyond the differences observed), and so they are when a task holds few pairs (`smallest_task`,
    the fewest pairs of any task: 2 a task, as with `--init 0-1`, covered 77% for a nominal 95%). Below
    MIN_DISCORDANT_FOR_BOOTSTRAP discordant pairs or MIN_PAIRS_PER_TASK_FOR_BOOTSTRAP pairs in a task, or where BCa is
    undefined, the score interval, valid at any discordance, is shown instead.
    """
    if bootstrap["method"] == "degenerate" or discordant == 0:
        reason = "no pair differs, so every bootstrap resample equals the data (a zero-width interval)"
    elif discordant < MIN_DISCORDANT_FOR_BOOTSTRAP:
        reason = (f"only {discordant} discordant pair(s): a bootstrap of so few cannot reach beyond the differences "
                  f"observed (it needs {MIN_DISCORDANT_FOR_BOOTSTRAP})")
    elif smallest_task < MIN_PAIRS_PER_TASK_FOR_BOOTSTRAP:
        reason = (f"a task holds only {smallest_task} pair(s): a bootstrap that resamples within tasks is too narrow "
                  f"with so few (it needs {MIN_PAIRS_PER_TASK_FOR_BOOTSTRAP} a task)")
    elif bootstrap["bca"] is None:
        reason = "BCa is undefined here (the observed difference sits at the edge of the bootstrap distribution)"
    else:
        return {"interval": bootstrap["bca"], "method": "BCa bootstrap", "confidence": bootstrap["confidence"],
                "reason": None}
    return {"interval": score["interval"], "method": "Tango score", "confidence": score["confidence"],
            "reason": reason}


def paired_counts(records: list[EpisodeRecord]) -> dict[str, Any]:
    """The 2x2 table by pair key. Records without their partner are listed in `unpaired` and set `error`."""
    arms: dict[str, dict[str, EpisodeRecord]] = {"unguarded": {}, "guarded": {}}
    duplicates = []
    for r in records:
        if r.pair_key in arms[r.arm]:
            duplicates.append(r.pair_key)
        arms[r.arm][r.pair_key] = r
    u, g = arms["unguarded"], arms["guarded"]
    unpaired = sorted(set(u) ^ set(g))
    out: dict[str, Any] = {"unpaired": unpaired}
    if unpaired or duplicates:
        keys = sorted(set(u) & set(g))
        d = discordance([u[k].success for k in keys], [g[k].success for k in keys])
        out.update({k: v for k, v in d.as_dict().items() if k != "difference"})
        out["difference"] = None
        problems = []
        if unpaired:
            problems.append(f"{len(unpaired)} episode(s) have no partner in the other arm (first: {unpaired[0]})")
        if duplicates:
            problems.append(f"{len(duplicates)} pair key(s) appear twice in one arm (first: {duplicates[0]})")
        out["error"] = "; ".join(problems) + "; resume the run to complete the pairs"
        return out
    keys = sorted(u)
    d = discordance([u[k].success for k in keys], [g[k].success for k in keys])
    out.update(d.as_dict())
    return out


def describe_condition(stress_id: str, condition: StressCondition | None) -> dict[str, Any]:
    """The summary's `stress` entry: what the condition says of itself (`StressCondition.describe`); for an id the
    run did not declare, the id as its label and no severity (so it joins no sweep)."""
    if condition is None:
        return {"label": stress_id, "severity": None, "parts": []}
    return condition.describe()


def sweeps(conditions: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Stress labels that appear at two or more severities, each with its conditions in severity order."""
    by_label: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for sid, entry in conditions.items():
        info = entry["stress"]
        if info["severity"] is not None:
            by_label[info["label"]].append({"severity": info["severity"], "stress_id": sid})
    return {label: sorted(v, key=lambda x: x["severity"]) for label, v in by_label.items() if len(v) >= 2}


def _counts(records: list[EpisodeRecord], confidence: float) -> dict[str, Any]:
    n = len(records)
    s = sum(r.success for r in records)
    rate = wilson(s, n, confidence)
    return {
        "episodes": n,
        "successes": s,
        "success_rate": rate.rate,
        "wilson": None if n == 0 else [rate.low, rate.high],
        "errors": sum(r.error is not None for r in records),
    }


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b
