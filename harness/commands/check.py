"""`rcrm-harness check RUN_DIR [RUN_DIR ...] --non-regression [--margin 0.02]`: a CI gate on the clean condition.

Three verdicts from the paired clean episodes (Tango's score interval for guarded - unguarded, exact McNemar):
exit 0 non-inferiority shown (the interval's lower end, a one-sided 97.5% bound, is above -margin); exit 1
regression (guarded significantly worse by exact one-sided McNemar at 2.5%, or the difference at or below -margin);
exit 3 inconclusive (neither shown nor refuted: the line says how many pairs at this discordance would show it);
exit 2 when the run cannot be judged (no paired clean condition, a missing partner in a pair). One verdict line,
on stdout, differences in percentage points.

Several RUN_DIRs are judged as one set of pairs: the same arms run on disjoint pairs (init states 0-19 in one run,
20-49 in another, or other tasks or seeds). They must agree in everything but which pairs they hold (backbone and its
options and checkpoint, guard and its options and calibration, step budget, versions, and the judged condition's
definition), and no pair may be in two of them; otherwise the command refuses with one line that names the
difference. Pooling is what a larger run would have given: a gate on 50 pairs instead of two inconclusive ones on 20
and 30.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from harness.commands.compare import SCOPE_KEYS, condition_differences, harness_differences, value_differences
from harness.errors import UsageError
from harness.results.stats import DEFAULT_MARGIN, VERDICT_EXIT_CODES
from harness.results.verdict import CLEAN, VERDICT_WORDS, verdict_line  # noqa: F401 - VERDICT_WORDS read from here



def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="gate: exit 0 non-inferior, 1 regression, 3 inconclusive, 2 cannot judge",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="a paired run; several runs of the same arms on disjoint pairs are judged as one set")
    p.add_argument("--non-regression", action="store_true",
                   help="judge non-inferiority of the guarded arm on the clean condition")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                   help=f"allowed drop in success rate, as a fraction (default {DEFAULT_MARGIN} = 2 points)")
    p.add_argument("--condition", default=CLEAN, help="stress condition to judge (default: none, the clean case)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from harness.report import RunDirError, load_run

    if not args.non_regression:
        raise UsageError("say what to check: add --non-regression")
    if not 0 <= args.margin < 1:
        raise UsageError(f"--margin {args.margin}: must be in [0, 1) (a difference in success rate)")
    if len(set(map(os.path.realpath, args.runs))) < len(args.runs):
        raise UsageError("a RUN_DIR is named twice: its pairs would count twice; name each run once")
    try:
        runs = [load_run(d, margin=args.margin, with_summary=len(args.runs) == 1) for d in args.runs]
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    for run, name in zip(runs, args.runs):
        note = run.unfinished_note(name)
        if note:  # the verdict stands for the pairs written so far: say so, so a gate on a live run is not misread
            print(f"note: {note}", file=sys.stderr)
    entry = _condition_entry(runs[0].summary, args.runs[0], args.condition) if len(runs) == 1 else \
        pooled_entry(runs, args.runs, args.condition, args.margin)
    paired = entry.get("paired")
    where = args.runs[0] if len(runs) == 1 else f"{len(runs)} runs pooled"
    if paired is None:
        raise UsageError(f"{where}: condition '{args.condition}' has no guarded arm; run it with --guard on")
    if paired.get("error"):
        raise UsageError(f"{where}: cannot judge '{args.condition}': {paired['error']}")
    ni = paired["non_inferiority"]
    print(verdict_line(ni, args.condition, runs=len(runs)))
    return VERDICT_EXIT_CODES[ni["verdict"]]


def _condition_entry(summary: dict[str, Any], name: str, condition: str) -> dict[str, Any]:
    conditions = summary["conditions"]
    if condition not in conditions:
        raise UsageError(f"{name} has no stress condition '{condition}' "
                         f"(it has: {', '.join(conditions)}); run it with --stress none, or pass --condition")
    return conditions[condition]


def pooled_entry(runs: list[Any], names: list[str], condition: str, margin: float) -> dict[str, Any]:
    """The summary entry of `condition` over the pairs of several runs, after checking that they may be pooled."""
    from harness.pipeline.config import StressCondition
    from harness.results.summary import summarize

    first, name0 = runs[0], names[0]
    for run, name in zip(runs, names):
        held = sorted({r.stress_id for r in run.records})
        if condition not in held:
            raise UsageError(f"{name} has no stress condition '{condition}' (it has: {', '.join(held)}); "
                             "every pooled run must hold the condition judged")
    for run, name in zip(runs[1:], names[1:]):
        pa, pb = first.protocol, run.protocol
        differs = [d for key in sorted(set(pa) | set(pb)) if key not in SCOPE_KEYS
                   for d in value_differences(key, pa.get(key), pb.get(key))]
        differs += [d for d in harness_differences(first.manifest, run.manifest) if d.startswith("checkpoint_digest")]
        sa, sb = (pa.get("stress") or {}).get(condition), (pb.get("stress") or {}).get(condition)
        if sa is not None and sb is not None:
            differs += condition_differences(condition, sa, sb)
        if differs:
            raise UsageError(f"cannot pool {name0} and {name}: they are not the same arms ({'; '.join(differs)}); "
                             "pool only runs that differ in which pairs they hold (init states, tasks, seeds)")
        notes = harness_differences(first.manifest, run.manifest)
        if notes:  # the protocol (guard and backbone versions included) agrees: another commit is worth a word only
            print(f"note: {name0} and {name} were made by different harness builds ({'; '.join(notes)})",
                  file=sys.stderr)
    owner: dict[str, str] = {}
    records = []
    for run, name in zip(runs, names):
        for r in run.records:
            if r.stress_id != condition:
                continue
            if owner.setdefault(r.pair_key, name) != name:
                raise UsageError(f"{owner[r.pair_key]} and {name} both hold pair {r.pair_key}: pooling would count "
                                 "it twice; pool runs on disjoint init states, tasks or seeds")
            records.append(r)
    try:
        conditions = StressCondition.all_from_config(first.manifest.get("config", {}))
    except (ValueError, KeyError, TypeError):
        conditions = ()
    return summarize(records, stress_conditions=conditions, margin=margin)["conditions"][condition]
