"""`rcrm-harness check RUN_DIR --non-regression [--margin 0.02]`: a CI gate on the clean condition.

Exit 0 when the guard is non-inferior on the clean condition (the lower bound of the 95% paired interval of
guarded - unguarded is above -margin), 1 when it is not, 2 when the run cannot be judged (no paired clean
condition, a missing partner in a pair). One line of verdict with the interval, on stdout.
"""

from __future__ import annotations

import argparse

from harness.errors import UsageError
from harness.stats import DEFAULT_MARGIN

CLEAN = "none"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="gate: exit 1 when the guard regresses the clean success rate",
                       description=__doc__)
    p.add_argument("run", metavar="RUN_DIR")
    p.add_argument("--non-regression", action="store_true",
                   help="pass when the 95%% paired interval's lower bound is above -margin")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                   help=f"allowed drop in success rate (default {DEFAULT_MARGIN} = 2 points)")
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
    verdict = "PASS" if ni["passes"] else "FAIL"
    relation = ">" if ni["passes"] else "<="
    print(f"{verdict} non-regression ({args.condition}, {paired['pairs']} pairs): guarded - unguarded = "
          f"{ni['difference']:+.4f}, {int(100 * ni['confidence'])}% {ni['interval_method']} interval "
          f"[{ni['lower']:+.4f}, {ni['upper']:+.4f}]; lower bound {relation} -{ni['margin']:g}")
    return 0 if ni["passes"] else 1
