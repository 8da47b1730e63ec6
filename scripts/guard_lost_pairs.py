"""Per run of a campaign: the paired table row, and for every pair the guard lost (unguarded success, guarded
failure) what its accepted decisions said: why each repair looked better than the chunk it replaced.

    python scripts/guard_lost_pairs.py results/fam/base [--rows-only]

Run from the repository root (it imports harness).

Reads each run's records.jsonl (summary recomputed as scripts/guard_tables.py does). A lost pair whose guarded
episode accepted no repair lost to nothing the guard did (the arms differ only by what the guard changed, so such a
pair cannot exist while the stress is shared); one with repairs lists them, first to last: step, the repair kind,
rho before -> after (and where rho came from), the received chunk's clean p-value, and the record's `why`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from guard_tables import HEADER, condition_row, inits_of, load, step_repairs  # noqa: E402


def pairs(records: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for r in records:
        if r.get("type") == "episode":
            out.setdefault(r["pair_key"], {})[r["arm"]] = r  # the last attempt wins, as final_records does
    return out


def lost_pair_lines(key: str, guarded: dict[str, Any]) -> list[str]:
    rep = guarded.get("guard_report") or {}
    repaired = step_repairs(rep)
    lines = [f"- `{key}` (task {guarded['task_id']}, init {guarded['init_index']}): "
             f"{rep.get('interventions', 0) - repaired} of {rep.get('reviewed', 0)} reviewed chunks changed, "
             f"{repaired} single actions repaired before env.step, "
             f"{rep.get('flagged', 0)} flagged, {rep.get('kept_flagged', 0)} kept, "
             f"{rep.get('extra_queries', 0)} extra queries; steps {rep.get('intervention_steps', [])}"]
    for d in rep.get("decisions", []):
        if not d.get("accepted"):
            continue
        if d.get("kind") == "action":
            lines.append(f"  - step {d['step']}: pre-execution rule check, {d['why']}")
            continue
        recv = d.get("received") or {}
        lines.append(f"  - step {d['step']}: {d['chosen']} replaced the received chunk (p {recv.get('p')}, failed "
                     f"rules {recv.get('rules', [])}), rho {d.get('rho_before')} -> {d.get('rho_after')} "
                     f"({d.get('risk_source')}): {d['why']}")
    if rep.get("decisions_dropped"):
        lines.append(f"  - ({rep['decisions_dropped']} later decisions beyond log_limit; compact repair log: "
                     f"{rep.get('repairs', [])[-5:]} ...)")
    return lines


def false_alarm_of(run: Path) -> float:
    """The run's guard `false_alarm` (its manifest's guard options, else the guard's default)."""
    from harness.plugins.rcrm.params import RcrmParams

    opts = json.loads((run / "manifest.json").read_text())["protocol"].get("guard_opts") or {}
    return float(opts.get("false_alarm", RcrmParams().false_alarm))


def gripper_evidence(records: list[dict[str, Any]], false_alarm: float) -> str:
    """How often a guarded episode's logged decisions took the gripper-evidence path: flagged only by the reversal
    rule on a chunk whose clean p-value is above `false_alarm`, so the guard re-drew before acting; repaired (the
    decision was accepted: a re-draw disagreed) or kept (every re-draw agreed, none was possible, or no candidate
    lowered the risk); and of the repairs, how many a rule-clean re-draw that kept the chunk's gripper switch
    confirmed (then only candidates keeping the switch could be chosen)."""
    kept = repaired = confirmed = episodes = 0
    for r in records:
        if r.get("type") != "episode" or r.get("arm") != "guarded":
            continue
        hit = False
        for d in (r.get("guard_report") or {}).get("decisions", []):
            recv = d.get("received") or {}
            if d.get("kind") != "chunk" or set(recv.get("rules") or {}) != {"reversal"} or recv.get("p", 0) <= false_alarm:
                continue
            hit = True
            if d.get("accepted"):
                repaired += 1
                confirmed += "confirmed by rule-clean re-draw" in d.get("why", "")
            else:
                kept += 1
        episodes += hit
    return (f"gripper-evidence path (logged decisions): {kept} kept as received, {repaired} repaired after a "
            f"disagreeing re-draw ({confirmed} of them to a switch a rule-clean re-draw confirmed), in {episodes} "
            "guarded episodes")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("campaign", type=Path)
    ap.add_argument("--rows-only", action="store_true")
    args = ap.parse_args()
    rows, analyses = [], []
    for run in sorted(p for p in args.campaign.iterdir() if p.is_dir()):
        loaded = load(run) if (run / "records.jsonl").exists() else None
        if loaded is None:
            continue
        summary, records = loaded
        # one row and one analysis per stress condition: a run with --severity 1,5 or several --stress holds many
        for stress_id, c in summary["conditions"].items():
            recs = [r for r in records if r.get("type", "episode") == "episode" and r.get("stress_id") == stress_id]
            label = run.name if len(summary["conditions"]) == 1 else f"{run.name} {stress_id}"
            rows.append(condition_row(f"{label} (init {inits_of(run)})", c, recs))
            lost = [(k, arms["guarded"]) for k, arms in sorted(pairs(recs).items())
                    if set(arms) == {"guarded", "unguarded"} and arms["unguarded"]["success"]
                    and not arms["guarded"]["success"]]
            analyses.append(f"\n#### {label}: {len(lost)} lost pair(s); {gripper_evidence(recs, false_alarm_of(run))}\n")
            for key, g in lost:
                analyses += lost_pair_lines(key, g)
    print(HEADER)
    print("\n".join(rows))
    if not args.rows_only:
        print("\n".join(analyses))


if __name__ == "__main__":
    main()
