"""The sample guard's table: one markdown row per (task, stress, proposal, selector, K) over one or more runs:
guarded success with its Wilson 95% interval, the unguarded arm's on the same pairs, the mean action error (the chosen
candidate's distance to the scripted expert's chunk, over every labelled query), the proposals' mean spread, and
the queries where the expert could not plan. Rows whose selector or label reads the simulator say privileged.

    python scripts/ceiling_table.py RUN_DIR [RUN_DIR ...]

A second table gives the action error against k at the states each run visited: the mean over its labelled
queries of the smallest distance among candidates 0..k-1, for k = 1, 2, 4, ... up to the run's K. Candidate i is
keyed by its index, not by K, so these are the candidates a run with K = k would have had at those states (the
oracle verifier's curve, free of the state distribution a different K leads to).

Each RUN_DIR is an `rcrm-harness run --guard sample ...` directory (both arms, or `--only-arm guarded`); the
numbers are recomputed from its records.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path
from typing import Any

HEADER = ("| task | stress | proposal | selector | K | guarded success (95% CI) | unguarded success (95% CI) | mean action error "
          "| mean spread | expert could not plan |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def rows_of(run: Path) -> dict[tuple, dict[str, Any]]:
    """Per (task, stress, proposal, selector, K, privileged): the guarded and unguarded outcomes and the labelled queries."""
    from harness.report.data import load_run

    data = load_run(run, with_summary=False)
    guard = data.manifest.get("guard") or {}
    if guard.get("name") != "sample":
        raise ValueError(f"{run} is not a run of the sample guard (guard: {guard.get('name')})")
    unguarded = {(r.pair_key): r.success for r in data.records if r.arm == "unguarded"}
    out: dict[tuple, dict[str, Any]] = {}
    for rec in data.records:
        if rec.arm != "guarded":
            continue
        report = rec.guard_report or {}
        key = (rec.task_id, rec.stress_id, report.get("proposal"), report.get("selector"), report.get("k"), bool(rec.privileged))
        row = out.setdefault(key, {"guarded": [], "unguarded": [], "errors": [], "spreads": [], "unplanned": 0,
                                   "distances": []})
        row["guarded"].append(rec.success)
        if rec.pair_key in unguarded:
            row["unguarded"].append(unguarded[rec.pair_key])
        for d in report.get("decisions", []):
            if "action_error" in d:
                row["errors"].append(d["action_error"])
                row["distances"].append(d["distances"])
            row["spreads"].append(d["spread"]["pairwise"])
            row["unplanned"] += int("expert" in d)
    return out


def rate(outcomes: list[bool]) -> str:
    from harness.results.stats import wilson

    if not outcomes:
        return "-"
    r = wilson(sum(outcomes), len(outcomes))
    return f"{r.successes}/{r.n} ({100 * r.low:.0f}-{100 * r.high:.0f}%)"


def mean(values: list[float]) -> str:
    return f"{sum(values) / len(values):.4f}" if values else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+")
    args = ap.parse_args()
    from harness.report.data import RunDirError

    merged: dict[tuple, dict[str, Any]] = defaultdict(lambda: {"guarded": [], "unguarded": [], "errors": [],
                                                               "spreads": [], "unplanned": 0, "distances": []})
    try:  # every run read before the first line is printed: a wrong path is one line, not half a table
        for run in args.runs:
            for key, row in rows_of(run).items():
                into = merged[key]
                for name in ("guarded", "unguarded", "errors", "spreads", "distances"):
                    into[name] += row[name]
                into["unplanned"] += row["unplanned"]
    except (RunDirError, ValueError) as exc:
        ap.exit(2, f"ceiling_table: {exc}\n")
    print(HEADER)
    for key in sorted(merged, key=lambda k: (k[0], k[1], str(k[2]), str(k[3]), k[4] or 0)):
        task, stress, proposal, selector, k, privileged = key
        row = merged[key]
        label = f"{selector} (privileged)" if privileged else str(selector)
        print(f"| {task} | {stress} | {proposal} | {label} | {k} | {rate(row['guarded'])} | {rate(row['unguarded'])} | "
              f"{mean(row['errors'])} | {mean(row['spreads'])} | {row['unplanned']} |")
    curves = [(key, merged[key]["distances"]) for key in sorted(merged, key=lambda k: (k[0], k[1], str(k[2]), k[4] or 0))
              if merged[key]["distances"]]
    if curves:
        print("\n| task | stress | proposal | run's K | k | mean best-of-k action error | labelled queries |\n"
              "| --- | --- | --- | --- | --- | --- | --- |")
    for (task, stress, proposal, _selector, k_run, _privileged), distances in curves:
        for k in best_of_ks(k_run or 1):
            best = [min(d[:k]) for d in distances]
            print(f"| {task} | {stress} | {proposal} | {k_run} | {k} | {mean(best)} | {len(best)} |")


def best_of_ks(k_run: int) -> list[int]:
    """1, 2, 4, ... up to `k_run`, and `k_run` itself."""
    ks = [1]
    while ks[-1] * 2 <= k_run:
        ks.append(ks[-1] * 2)
    return ks if ks[-1] == k_run else ks + [k_run]


if __name__ == "__main__":
    main()
