"""One markdown row per stress condition of one or more paired runs (unguarded vs guarded): success of each arm,
the paired difference with its interval, won/lost pairs, exact McNemar p (and Holm-adjusted across the run's
conditions), the guard's interventions and what they cost. The table behind docs/learned-policy.md.

    python scripts/stress_table.py RUN_DIR [RUN_DIR ...] [--title TEXT]

Statistics are recomputed from each run's records with the current harness (the function `rcrm-harness report`
uses), so an old summary.json cannot disagree with the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from guard_tables import HEADER, condition_row, inits_of


def load_run(run: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The summary as `rcrm-harness report` computes it (with the run's stress conditions), and the final records."""
    from harness.report.data import load_run as load

    data = load(run)
    return data.summary, [json.loads(r.to_json()) for r in data.records]


def label_of(stress_id: str, entry: dict[str, Any]) -> str:
    from harness.interfaces.reach import DOES_NOT_REACH

    reach = entry.get("reach") or {}
    note = " (does not reach this backbone)" if reach.get("status") == DOES_NOT_REACH else ""
    return f"{stress_id}{note}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    from harness.report.data import RunDirError

    try:  # every run read before the first line is printed: a wrong path is one line, not half a table
        loaded = [(run, *load_run(run)) for run in args.runs]
    except RunDirError as exc:
        ap.exit(2, f"stress_table: {exc}\n")
    if args.title:
        print(args.title + "\n")
    head, rule = HEADER.split("\n")
    print(f"{head} McNemar p, Holm-adjusted over the run's conditions |\n{rule} --- |")
    for run, summary, records in loaded:
        for stress_id, entry in summary["conditions"].items():
            if "mcnemar" not in entry.get("paired", {}):  # an arm still running: no pairs yet
                continue
            recs = [r for r in records if r["stress_id"] == stress_id]
            row = condition_row(label_of(stress_id, entry), entry, recs)
            holm = entry["paired"]["mcnemar"].get("p_holm")
            print(row + (f" {holm:.2g} |" if holm is not None else " |"))
    print("\ninit states: " + ", ".join(f"{run.name}: {inits_of(run)}" for run in args.runs))


if __name__ == "__main__":
    main()
