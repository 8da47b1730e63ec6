"""Which saved checkpoint a learned policy is evaluated with: the one with most clean successes on validation
placements, read from one unguarded run per checkpoint. The training loss is no guide here: on LIBERO-Spatial task 0
it fell from 0.16 to 0.14 between steps 4000 and 6000 while clean success fell from 11/20 to 1/20
(docs/learned-policy.md), so the last checkpoint can be the worst one.

    python scripts/select_checkpoint.py RUN_DIR [RUN_DIR ...] [--json FILE]

RUN_DIRs are given oldest checkpoint first (the recipe's glob over train/checkpoints/NNNNNN does that). The rule: the
last checkpoint, unless an earlier one solved strictly more episodes; among earlier ones tied at the top, the latest.
So selection departs from the usual "take the last checkpoint" only where the validation runs say it should.

The validation placements must be disjoint from everything the evaluation later reports on, or the reported rate is
flattered by the choice: scripts/learned_policy_recipe.sh uses fresh:10@2 (demonstrations are fresh:N@0, the guard's
calibration fresh:10@1, the evaluation the official init states). Every run must cover the same placements with the
same horizon, backbone and options other than the checkpoint, be complete and clean (`--stress none`); anything else
is refused in one line, before anything is written. Episodes that ended in an error count as failures (the harness's
rule) and are shown in their own column.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Candidate:
    run: str
    checkpoint: str
    successes: int
    episodes: int
    errors: int  # episodes that ended in an exception, a NaN action or a time-out: counted as failures, and shown
    wilson: tuple[float, float]


class SelectionError(ValueError):
    pass


def setting(manifest: dict[str, Any]) -> dict[str, Any]:
    """Everything but the checkpoint: two runs are comparable only when this is equal (the placements, the horizon,
    the backbone and its other options, e.g. the resize)."""
    c = manifest.get("config", {})
    opts = {k: v for k, v in dict(c.get("backbone_opts", ())).items() if k != "path"}
    return {"suite": c.get("suite"), "tasks": list(c.get("tasks", ())), "inits": list(c.get("inits", ())),
            "init_source": c.get("init_source"), "init_seed": c.get("init_seed"), "seed": c.get("seed"),
            "max_steps": c.get("max_steps"), "backbone": c.get("backbone"), "backbone_opts": opts,
            "guard": c.get("guard")}


def candidate(run: Path) -> tuple[Candidate, dict[str, Any]]:
    from harness.report.data import load_run
    from harness.results.stats import wilson

    data = load_run(run, with_summary=False)
    config = data.manifest.get("config", {})
    path = dict(config.get("backbone_opts", ())).get("path")
    if not path:
        raise SelectionError(f"{run}: its backbone has no path option, so it names no checkpoint")
    stressed = sorted(({r.stress_id for r in data.records} | set(data.manifest.get("stress", {}))) - {"none"})
    if stressed:
        raise SelectionError(f"{run} holds stressed episodes ({', '.join(stressed)}): select on a clean run "
                             f"(--stress none)")
    episodes = [r for r in data.records if r.arm == "unguarded"]
    planned = len(config.get("tasks", ())) * len(config.get("inits", ()))
    if len(episodes) < planned:
        raise SelectionError(f"{run} has {len(episodes)} of its {planned} unguarded episodes (still running, or "
                             f"stopped: finish it with --resume)")
    successes = sum(bool(r.success) for r in episodes)
    errors = sum(r.error is not None for r in episodes)
    rate = wilson(successes, len(episodes))
    return (Candidate(str(run), path, successes, len(episodes), errors, (rate.low, rate.high)),
            setting(data.manifest))


def select(runs: list[Path]) -> tuple[Candidate, list[Candidate]]:
    found = [candidate(r) for r in runs]
    first = found[0][1]
    for (c, where), run in zip(found, runs):
        differs = {k: (v, first[k]) for k, v in where.items() if v != first[k]}
        if differs:
            said = "; ".join(f"{k} {a!r} vs {b!r}" for k, (a, b) in differs.items())
            raise SelectionError(f"{run} was evaluated otherwise than {runs[0]} ({said}): selection compares like "
                                 f"with like")
    checkpoints = [c.checkpoint for c, _ in found]
    if len({Path(p).resolve() for p in checkpoints}) < len(checkpoints):
        raise SelectionError("two runs evaluate the same checkpoint: " + ", ".join(checkpoints))
    candidates = [c for c, _ in found]
    best = max(c.successes for c in candidates)
    chosen = [c for c in candidates if c.successes == best][-1]  # ties: the latest checkpoint among the best
    return chosen, candidates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+", help="one clean unguarded run per checkpoint, oldest first")
    ap.add_argument("--json", type=Path, help="write the choice and every candidate here")
    args = ap.parse_args()
    from harness.report.data import RunDirError

    try:
        chosen, candidates = select(args.runs)
    except (RunDirError, SelectionError) as exc:
        ap.exit(2, f"select_checkpoint: {exc}\n")
    print("| checkpoint | clean successes | Wilson 95% | episodes ended by an error |\n| --- | --- | --- | --- |")
    for c in candidates:
        mark = " **(chosen)**" if c is chosen else ""
        print(f"| {c.checkpoint}{mark} | {c.successes}/{c.episodes} | "
              f"[{100 * c.wilson[0]:.0f}, {100 * c.wilson[1]:.0f}] | {c.errors} |")
    print(f"\nchosen: {chosen.checkpoint}")
    if args.json:
        args.json.write_text(json.dumps({"chosen": asdict(chosen), "candidates": [asdict(c) for c in candidates],
                                         "rule": "most clean successes; ties to the latest checkpoint"}, indent=2))


if __name__ == "__main__":
    sys.exit(main())
