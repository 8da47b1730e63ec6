"""`rcrm-harness demos`: successful episodes of any backbone, written as a LeRobot dataset for `lerobot-train`.

    rcrm-harness demos --suite spatial --tasks 0 --init fresh:50 --out demos/spatial-t0 --resize 128

This is an ordinary `rcrm-harness run` (same runner, workers, records, manifest, progress bar, resume) of one arm,
unguarded, with every step's frames captured (`run --demo-frames`); the run's records go to `--run-dir` (default
`<out>.run`). The dataset is then written from the saved episodes: successes only, unless `--keep-failed`
(failures are then kept and flagged in `meta/rcrm_harness.json`). Demonstrations should come from init sources
disjoint from the official 50 init states (fresh placements, `--init fresh:N`), so that a policy trained on them is
evaluated on states it never saw; `--stress` adds stressors (sim stressors make augmented data).

`--label intended` labels each frame with the demonstrator's own action for that step instead of the action the
simulator received. Under an action stressor (e.g. `--stress action-noise --severity 2`) that is DART-style data:
the noise carries the robot off the expert's path, into the states a cloned policy drifts into, and the labels are
what the expert planned from there (re-planned at each of its queries).
Without an action stressor both labels are the same actions. The run keeps both, so `--resume` re-exports with
either label without running an episode again.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.commands.options import add_output_options, add_run_options, out_to_resume, run_values
from harness.errors import UsageError

DEFAULT_INIT = "fresh:50"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demos", help="write successful episodes as a LeRobot dataset (for lerobot-train)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_options(p, init_default=DEFAULT_INIT, guard=False)
    p.add_argument("--resize", type=int, default=0, metavar="SIZE",
                   help="store frames at SIZE x SIZE (area mean; must divide 256); 0 = native 256 (default). "
                        "Evaluate the trained policy with --backbone-opt resize=SIZE")
    p.add_argument("--keep-failed", action="store_true", help="keep failed episodes too (flagged in the metadata)")
    p.add_argument("--label", choices=("executed", "intended"), default="executed",
                   help="each frame's action: the one executed (default), or the demonstrator's own before any "
                        "action stressor (DART-style, with --stress action-noise)")
    p.add_argument("--repo-id", help="the dataset's repo_id (default: rcrm-harness/<out folder name>)")
    add_output_options(p, "dataset folder (created; rebuilt from the run on --resume)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from harness.results.records import read_records
    from harness.pipeline.plan import final_records

    if not args.suite:
        raise UsageError("--suite is required (e.g. --suite spatial)")
    if not out_to_resume(args):
        raise UsageError("--out is required: the dataset folder to write (e.g. --out demos/spatial-t0)")
    out = Path(args.out)
    run_dir = Path(args.run_dir) if args.run_dir else out.with_name(out.name + ".run")
    if out.exists() and not args.resume:
        raise UsageError(f"--out {out} exists: remove it, choose another --out, or add --resume")
    try:
        import lerobot.datasets.lerobot_dataset  # noqa: F401
    except ImportError:
        raise UsageError("demos writes a LeRobot dataset: pip install 'rcrm-harness[lerobot]'") from None
    from harness.api.build import build_run
    from harness.api.session import execute

    # one arm, unguarded, every step's frames kept
    config, registry = build_run(run_values(args).but(guard="off", demo_frames=args.resize))
    code = execute(getattr(args, "argv", ["demos"]), config, registry, run_dir,
                   resume=bool(args.resume and run_dir.exists()), progress=not args.no_progress)
    if code != 0:
        return code
    from harness.demos.export import export

    records = [r for r in final_records(read_records(run_dir / "records.jsonl")) if r.arm == "unguarded"]
    meta = {
        "suite": config.suite,
        "backbone": config.backbone,
        "backbone_opts": dict(config.backbone_opts),
        "privileged_demonstrator": any(r.privileged for r in records),
        "tasks": list(config.tasks),
        "init": args.init,
        "init_source": config.init_source,
        "init_seed": config.init_seed,
        "inits": list(config.inits),
        "seed": config.seed,
        "stress": [c.stress_id for c in config.conditions],
        "run_dir": str(run_dir),
        "command": ["rcrm-harness", *getattr(args, "argv", [])],
    }
    try:
        summary = export(records, run_dir, out, size=args.resize, repo_id=args.repo_id or f"rcrm-harness/{out.name}",
                         keep_failed=args.keep_failed, meta=meta, label=args.label)
    except ValueError as exc:  # refused before the dataset is touched; the run's episodes stay for another export
        raise UsageError(f"demos: {exc}") from None
    print(f"demos: {summary.line()} -> {out}", file=sys.stderr)
    return 0 if summary.kept else 1
