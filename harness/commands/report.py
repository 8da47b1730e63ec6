"""`rcrm-harness report RUN_DIR [RUN_DIR ...]`: report.md and a self-contained report.html per run (or one for all).

Without `--out`, each run directory gets its own report. With `--out DIR`, one report covering every run given is
written to DIR (Holm's adjustment then spans all their comparisons).

`rcrm-harness report --index DIR [--out FILE]` instead writes one page listing every run under DIR (any folder with a
manifest.json, published runs included): suite, backbone, stress, guard, pairs, the paired difference, the clean
verdict and a link to each run's report.html (default DIR/index.html).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.errors import UsageError
from harness.results.stats import DEFAULT_MARGIN


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write report.md and report.html for one or more runs", description=__doc__)
    p.add_argument("runs", nargs="*", metavar="RUN_DIR", help="run directories (with manifest.json, records.jsonl)")
    p.add_argument("--out", help="write one combined report for all runs into this directory (with --index: the "
                                 "page's file, default DIR/index.html)")
    p.add_argument("--index", metavar="DIR", help="write one HTML page listing every run under DIR instead")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                   help=f"non-inferiority margin on the success-rate difference (default {DEFAULT_MARGIN})")
    p.add_argument("--resamples", type=int, default=None, help="bootstrap resamples (default 10,000)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from harness.report import RunDirError, load_run, write_report

    if not 0 <= args.margin < 1:
        raise UsageError(f"--margin {args.margin}: must be in [0, 1) (a difference in success rate)")
    if args.resamples is not None and args.resamples < 100:
        raise UsageError(f"--resamples {args.resamples}: use at least 100 (default 10,000)")
    if args.index is not None:
        return write_run_index(args)
    if not args.runs:
        raise UsageError("name a RUN_DIR to report on, or --index DIR for a page listing every run under DIR")
    try:
        runs = [load_run(d, margin=args.margin, n_resamples=args.resamples) for d in args.runs]
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    targets = [(runs, Path(args.out))] if args.out else [([run], run.directory) for run in runs]
    for group, out_dir in targets:
        md, html = write_report(group, out_dir, margin=args.margin)
        print(f"report: {html} ({md.name} beside it)", file=sys.stderr)
    return 0


def write_run_index(args: argparse.Namespace) -> int:
    from harness.report.index import write_index

    root = Path(args.index)
    if args.runs:
        raise UsageError("--index DIR lists every run under DIR: drop the RUN_DIR arguments, or drop --index")
    if not root.is_dir():
        raise UsageError(f"--index {root}: not a directory (give the folder that holds the runs)")
    path, runs = write_index(root, Path(args.out) if args.out else None, margin=args.margin)
    if not runs:
        print(f"report: no run under {root} (no folder with a manifest.json); the page says so", file=sys.stderr)
    print(f"report: {path} ({runs} run(s) under {root})", file=sys.stderr)
    return 0
