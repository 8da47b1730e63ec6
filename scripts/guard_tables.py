"""Tables (markdown) and the robustness figure of a guard campaign (scripts/guard_campaign.sh), from each run's
summary.json (the statistics) and records.jsonl (guard counts per reviewed chunk).

    python scripts/guard_tables.py results/final [--figure FIGURE.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

SEVERITY_RUNS = {0: "clean", 1: "action-s1", 2: "action-s2", 3: "action-s3", 4: "action-s4", 5: "action-s5"}
ABLATIONS = ("full", "no-rule", "no-heuristic", "no-center", "requery-only", "clip-only")
OTHER = ("obs-noise", "proprio-noise", "lang-paraphrase")


def load(run: Path) -> tuple[dict[str, Any], list[dict[str, Any]]] | None:
    if not (run / "summary.json").exists():
        return None
    # Recomputed from the records with the current statistics (a summary.json written by an older harness may lack
    # keys, e.g. the shown interval), with the run's stress conditions: what `rcrm-harness report` reads.
    from harness.report.data import load_run

    summary = load_run(run).summary
    records = [json.loads(line) for line in (run / "records.jsonl").read_text().splitlines() if line.strip()]
    return summary, records


def condition(summary: dict[str, Any]) -> dict[str, Any]:
    (c,) = summary["conditions"].values()
    return c


def rate(arm: dict[str, Any]) -> str:
    lo, hi = arm["wilson"]
    return f"{arm['successes']}/{arm['episodes']} [{100 * lo:.0f}, {100 * hi:.0f}]"


def step_repairs(rep: dict[str, Any]) -> int:
    """Single actions one guard report repaired by the rule check just before env.step (the guard's kind "action"),
    as opposed to reviewed chunks it changed: that check can fire at every step of a chunk."""
    return int(rep.get("interventions_by", {}).get("action", 0))


def guard_counts(records: list[dict[str, Any]]) -> dict[str, float]:
    reports = [r["guard_report"] for r in records if r["arm"] == "guarded" and r.get("guard_report")]
    n = max(1, len(reports))
    total = {k: sum(rep.get(k, 0) for rep in reports)
             for k in ("reviewed", "flagged", "interventions", "extra_queries", "added_latency_s")}
    # Reported apart, so that a count of interventions is never read as a share of the reviewed chunks.
    total["step_repairs"] = sum(step_repairs(rep) for rep in reports)
    total["chunk_interventions"] = total["interventions"] - total["step_repairs"]
    total["episodes_with_intervention"] = sum(1 for rep in reports if rep.get("interventions", 0) > 0)
    total["episodes"] = len(reports)
    total["extra_per_episode"] = total["extra_queries"] / n
    total["latency_per_episode"] = total["added_latency_s"] / n
    return total


def compute_counts(records: list[dict[str, Any]]) -> dict[str, float]:
    """Per arm: backbone calls (compute paid) and channel re-draws per episode, and out-of-bounds actions."""
    out: dict[str, float] = {}
    for arm in ("unguarded", "guarded"):
        recs = [r for r in records if r["arm"] == arm]
        n = max(1, len(recs))
        out[f"{arm}_calls"] = sum(r["backbone_queries"] for r in recs) / n
        out[f"{arm}_redraws"] = sum(r.get("channel_redraws", 0) for r in recs) / n
        out[f"{arm}_oob"] = sum(r.get("out_of_bounds_actions", 0) for r in recs)
    return out


def paired_row(label: str, summary: dict[str, Any], records: list[dict[str, Any]]) -> str:
    return condition_row(label, condition(summary), records)


def condition_row(label: str, c: dict[str, Any], records: list[dict[str, Any]]) -> str:
    """One table row for one stress condition `c` of a summary; `records` are that condition's records."""
    p = c["paired"]
    m = p["mcnemar"]
    lo, hi = p["interval"]["interval"]  # BCa bootstrap where at least 10 pairs differ, else the score interval
    g = guard_counts(records)
    k = compute_counts(records)
    wall = c["arms"]["guarded"]["wall_s_mean"] - c["arms"]["unguarded"]["wall_s_mean"]
    return (f"| {label} | {rate(c['arms']['unguarded'])} | {rate(c['arms']['guarded'])} | "
            f"{100 * p['difference']:+.0f} [{100 * lo:+.0f}, {100 * hi:+.0f}] ({p['interval']['method']}) | "
            f"{m['guarded_only']} / {m['unguarded_only']} | {m['p_two_sided']:.2g} | "
            f"{g['chunk_interventions']:.0f} / {g['reviewed']:.0f} ({g['flagged']:.0f} flagged) | {g['step_repairs']:.0f} | "
            f"{k['unguarded_calls']:.1f} / {k['guarded_calls']:.1f} | {k['guarded_redraws']:.1f} | "
            f"{k['unguarded_oob']:.0f} / {k['guarded_oob']:.0f} | "
            f"{g['latency_per_episode']:.2f} | {wall:+.2f} |")


HEADER = ("| condition | unguarded | guarded | difference, pp [95% interval] | guarded only / unguarded only | "
          "McNemar p (exact, two-sided) | chunks changed / reviewed chunks | single actions repaired before env.step | backbone calls / episode, unguarded / guarded | "
          "channel re-draws / episode | out-of-bounds actions, unguarded / guarded | "
          "guard time s / episode | wall s / episode vs unguarded |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def inits_of(run: Path) -> str:
    """The init states a run covered, from its manifest (e.g. "0-4")."""
    if not (run / "manifest.json").exists():
        return "?"
    inits = json.loads((run / "manifest.json").read_text())["config"]["inits"]
    if len(inits) == 1:
        return str(inits[0])
    return f"{inits[0]}-{inits[-1]}" if inits == list(range(inits[0], inits[-1] + 1)) else ",".join(map(str, inits))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("campaign", type=Path)
    ap.add_argument("--figure", type=Path, metavar="FIGURE.png", help="also write the robustness figure to this path")
    args = ap.parse_args()
    if not args.campaign.is_dir():  # one line, as for any bad input; not a traceback from iterdir()
        ap.exit(2, f"guard_tables: {args.campaign} is not a campaign directory\n")
    runs = {p.name: load(p) for p in args.campaign.iterdir() if p.is_dir()}
    runs = {k: v for k, v in runs.items() if v is not None}

    print(f"Severity sweep of `--stress action` (severity 0 = `--stress none`), official init states "
          f"{inits_of(args.campaign / 'clean')}:\n")
    print(HEADER)
    for sev, name in SEVERITY_RUNS.items():
        if name in runs:
            print(paired_row("clean" if sev == 0 else f"action@{sev}", *runs[name]))
    if "action-s4-nodelay" in runs:
        print(paired_row(f"action@4 without its delay (init {inits_of(args.campaign / 'action-s4-nodelay')})",
                         *runs["action-s4-nodelay"]))
    print(f"\nAblations at the default severity (action@3), init states {inits_of(args.campaign / 'abl-full')}:\n")
    print(HEADER)
    for v in ABLATIONS:
        if f"abl-{v}" in runs:
            print(paired_row(v, *runs[f"abl-{v}"]))
    print(f"\nStressors that do not reach the scripted expert (severity 3, init states "
          f"{inits_of(args.campaign / 'obs-noise')}):\n")
    print(HEADER)
    for name in OTHER:
        if name in runs:
            print(paired_row(name, *runs[name]))

    if args.figure:
        from harness.report import plots
        from harness.report.sections import forest_row

        series: dict[str, list[Any]] = {"unguarded": [], "guarded": []}
        diffs, levels = [], []
        for sev, name in SEVERITY_RUNS.items():
            if name not in runs:
                continue
            c = condition(runs[name][0])
            for arm in series:
                a = c["arms"][arm]
                series[arm].append(plots.RatePoint(sev, a["success_rate"], *a["wilson"]))
            diffs.append(forest_row(str(sev), c, None))
            levels.append(sev)
        png = plots.robustness_plot(series, diffs, levels, "scripted expert, LIBERO-Spatial: action stress")
        args.figure.write_bytes(png)
        print(f"\nfigure: {args.figure}")


if __name__ == "__main__":
    main()
