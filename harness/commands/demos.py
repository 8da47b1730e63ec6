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

from harness.commands.collection import add_collection_options, execute_run, forwarded_run_argv, out_to_resume
from harness.errors import UsageError

DEFAULT_INIT = "fresh:50"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demos", help="write successful episodes as a LeRobot dataset (for lerobot-train)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", help="suite name or alias (e.g. spatial)")
    p.add_argument("--backbone", default="scripted", help="backbone that demonstrates (default: scripted)")
    p.add_argument("--backbone-opt", action="append", default=[], metavar="KEY=VALUE", help="backbone option")
    p.add_argument("--tasks", help="task indices, e.g. 0,3,5-9 (default: all)")
    p.add_argument("--init", default=DEFAULT_INIT,
                   help=f"init source (default {DEFAULT_INIT}: fresh seeded placements, disjoint from the official "
                        f"init states)")
    p.add_argument("--stress", default="none", help="stressors during collection, comma-separated (default: none)")
    p.add_argument("--severity", help="stressor severity 0..5 (default: each stressor's default)")
    p.add_argument("--stress-opt", action="append", default=[], metavar="STRESSOR.PARAM=VALUE")
    p.add_argument("--resize", type=int, default=0, metavar="SIZE",
                   help="store frames at SIZE x SIZE (area mean; must divide 256); 0 = native 256 (default). "
                        "Evaluate the trained policy with --backbone-opt resize=SIZE")
    p.add_argument("--keep-failed", action="store_true", help="keep failed episodes too (flagged in the metadata)")
    p.add_argument("--label", choices=("executed", "intended"), default="executed",
                   help="each frame's action: the one executed (default), or the demonstrator's own before any "
                        "action stressor (DART-style, with --stress action-noise)")
    p.add_argument("--repo-id", help="the dataset's repo_id (default: rcrm-harness/<out folder name>)")
    p.add_argument("--out", required=False, help="dataset folder (created; rebuilt from the run on --resume)")
    add_collection_options(p)
    p.set_defaults(handler=main)


def _run_argv(args: argparse.Namespace, run_dir: Path) -> list[str]:
    argv = ["run", "--suite", args.suite, "--backbone", args.backbone, "--init", args.init, "--stress", args.stress,
            "--guard", "off", "--out", str(run_dir), "--demo-frames", str(args.resize), *forwarded_run_argv(args)]
    argv += [x for flag, value in (("--tasks", args.tasks), ("--severity", args.severity)) if value is not None
             for x in (flag, str(value))]
    for flag, values in (("--backbone-opt", args.backbone_opt), ("--stress-opt", args.stress_opt)):
        for v in values:
            argv += [flag, v]
    return argv


def main(args: argparse.Namespace) -> int:
    from harness.records import read_records
    from harness.plan import final_records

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
    code, config, _registry = execute_run(_run_argv(args, run_dir), run_dir, resume=args.resume,
                                          progress=not args.no_progress)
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
