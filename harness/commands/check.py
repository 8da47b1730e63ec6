"""`rcrm-harness check RUN_DIR --non-regression [--margin 0.02]`: a CI gate on the clean condition.

Three verdicts from the paired clean episodes (Tango's score interval for guarded - unguarded, exact McNemar):
exit 0 non-inferiority shown (the interval's lower end, a one-sided 97.5% bound, is above -margin); exit 1
regression (guarded significantly worse by exact one-sided McNemar at 2.5%, or the difference at or below -margin);
exit 3 inconclusive (neither shown nor refuted: the line says how many pairs at this discordance would show it);
exit 2 when the run cannot be judged (no paired clean condition, a missing partner in a pair). One verdict line,
on stdout, differences in percentage points.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from harness.errors import UsageError
from harness.stats import DEFAULT_MARGIN, VERDICT_EXIT_CODES

CLEAN = "none"
VERDICT_WORDS = {"shown": "NON-INFERIOR", "regression": "REGRESSION", "inconclusive": "INCONCLUSIVE"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="gate: exit 0 non-inferior, 1 regression, 3 inconclusive, 2 cannot judge",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", metavar="RUN_DIR")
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
    try:
        run = load_run(args.run, margin=args.margin)
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    note = run.unfinished_note(args.run)
    if note:  # the verdict stands for the pairs written so far: say so, so a gate on a live run is not misread
        print(f"note: {note}", file=sys.stderr)
    conditions = run.summary["conditions"]
    entry = conditions.get(args.condition)
    if entry is None:
        raise UsageError(f"{args.run} has no stress condition '{args.condition}' "
                         f"(it has: {', '.join(conditions)}); run it with --stress none, or pass --condition")
    paired = entry.get("paired")
    if paired is None:
        raise UsageError(f"{args.run}: condition '{args.condition}' has no guarded arm; run it with --guard on")
    if paired.get("error"):
        raise UsageError(f"{args.run}: cannot judge '{args.condition}': {paired['error']}")
    ni = paired["non_inferiority"]
    print(verdict_line(ni, args.condition))
    return VERDICT_EXIT_CODES[ni["verdict"]]


def verdict_line(ni: dict[str, Any], condition: str = CLEAN) -> str:
    """The one line a person reads: verdict, difference and interval in points, discordant counts, what would decide."""
    margin_pp = 100 * ni["margin"]
    head = (f"{VERDICT_WORDS[ni['verdict']]} ({condition}, {ni['pairs']} pairs; "
            f"{ni['guarded_only']} guarded-only, {ni['unguarded_only']} unguarded-only): guarded - unguarded = "
            f"{100 * ni['difference']:+.1f} pp, {int(round(100 * ni['confidence']))}% {ni['interval_method']} "
            f"interval [{100 * ni['lower']:+.1f}, {100 * ni['upper']:+.1f}] pp")
    if ni["verdict"] == "shown":
        return f"{head}; lower bound > -{margin_pp:.1f} pp: non-inferiority shown at margin {margin_pp:.1f} pp"
    if ni["verdict"] == "regression":
        if ni["difference"] <= -ni["margin"]:
            why = f"the difference is at or below -{margin_pp:.1f} pp"
        else:
            why = "guarded significantly worse"
        return (f"{head}; {why} (exact McNemar one-sided p = {ni['p_guarded_worse']:.3g}): regression")
    need = ni.get("pairs_needed")
    plan = (f"at this discordance about {need} pairs would show non-inferiority at {margin_pp:.1f} pp"
            if need else f"no run size at this discordance would show {margin_pp:.1f} pp")
    return (f"{head}; lower bound <= -{margin_pp:.1f} pp and no significant regression (exact McNemar one-sided "
            f"p = {ni['p_guarded_worse']:.3g}): inconclusive; {plan}")
