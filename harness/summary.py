"""summary.json: per-arm and per-task counts, and the paired difference, computed from the final records."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from harness.records import EpisodeRecord


def _counts(records: list[EpisodeRecord]) -> dict[str, Any]:
    n = len(records)
    s = sum(r.success for r in records)
    return {
        "episodes": n,
        "successes": s,
        "success_rate": (s / n) if n else None,
        "errors": sum(r.error is not None for r in records),
    }


def summarize(records: list[EpisodeRecord]) -> dict[str, Any]:
    """Counts per (stress condition, arm) and per task; paired difference where both arms exist."""
    by_condition: dict[str, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        by_condition[r.stress_id].append(r)
    conditions: dict[str, Any] = {}
    for stress_id, recs in by_condition.items():
        arms: dict[str, Any] = {}
        for arm in sorted({r.arm for r in recs}):
            arm_recs = [r for r in recs if r.arm == arm]
            per_task: dict[int, list[EpisodeRecord]] = defaultdict(list)
            for r in arm_recs:
                per_task[r.task_id].append(r)
            arms[arm] = {
                **_counts(arm_recs),
                "per_task": {str(t): _counts(v) for t, v in sorted(per_task.items())},
                "policy_queries_mean": _mean([r.policy_queries for r in arm_recs]),
                "wall_s_mean": _mean([r.wall_s for r in arm_recs]),
            }
        entry: dict[str, Any] = {"arms": arms}
        if {"unguarded", "guarded"} <= set(arms):
            entry["paired"] = paired_counts(recs)
        conditions[stress_id] = entry
    return {"type": "summary", "schema_version": 1, "conditions": conditions}


def paired_counts(records: list[EpisodeRecord]) -> dict[str, Any]:
    """Pairs by pair key; a record without its partner is an error, not a dropped row."""
    arms: dict[str, dict[str, EpisodeRecord]] = {"unguarded": {}, "guarded": {}}
    for r in records:
        arms[r.arm][r.pair_key] = r
    u, g = arms["unguarded"], arms["guarded"]
    unpaired = sorted(set(u) ^ set(g))
    keys = sorted(set(u) & set(g))
    both = sum(u[k].success and g[k].success for k in keys)
    only_g = sum(g[k].success and not u[k].success for k in keys)
    only_u = sum(u[k].success and not g[k].success for k in keys)
    n = len(keys)
    return {
        "pairs": n,
        "unpaired": unpaired,
        "both_succeed": both,
        "guarded_only": only_g,
        "unguarded_only": only_u,
        "neither": n - both - only_g - only_u,
        "difference": ((only_g - only_u) / n) if n else None,
    }


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None
