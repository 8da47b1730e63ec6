"""`rcrm-harness run`: paired arms, records, summary."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.api.build import build_run
from harness.commands.options import add_run_options, run_values
from harness.errors import UsageError
from harness.interfaces.registry import Registry, build_registry
from harness.pipeline.config import RunConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run episodes (the default command)", description=__doc__)
    add_run_options(p, episodes=True)
    p.add_argument("--calibration", metavar="FILE", help="RCRM-Guard calibration file written by `rcrm-harness calibrate`; default: "
                   "the one shipped for the backbone and suite if any (scripted on spatial), `none` for none")
    p.add_argument("--only-arm", choices=("guarded",), default=None,
                   help="run the guarded arm alone (no paired statistics): what `rest` collects with, or a guard "
                   "re-measured against an earlier run's unguarded records (default: both arms)")
    p.add_argument("--out", metavar="RUN_DIR", help="run directory (default: results/<run-id>)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR (or in --out): skip episodes whose record exists (default: a "
                        "new run, into an empty --out)")
    p.add_argument("--save-trajectories", action="store_true", help="write executed and proposed actions (.npz; default: off)")
    p.add_argument("--video", type=int, default=0, metavar="N", help="MP4s of the first N episodes per arm in each stress condition (default 0: none)")
    p.add_argument("--demo-frames", type=int, default=None, metavar="SIZE",
                   help="keep every step's frames (both cameras, SIZE x SIZE; 0 = native 256), state and executed "
                        "action in RUN_DIR/demos/ (what `rcrm-harness demos` exports); renders every step (default: off)")
    p.add_argument("--require-unprivileged", action="store_true",
                   help="refuse, before anything is written, a backbone or guard that reads the simulator (a "
                   "privileged expert or selector): for runs whose claim is what a deployed robot could do "
                   "(default: privileged ones run, and their records say so)")
    p.set_defaults(handler=main)


def config_from_args(args: argparse.Namespace) -> tuple[RunConfig, object]:
    """The run a parsed `run` command line asks for (`harness.api.build.build_run` of its values)."""
    return build_run(run_values(args))


def main(args: argparse.Namespace) -> int:
    from harness.infra.gl import start_probe
    from harness.api.session import execute, load_resume_config

    start_probe()  # the GL probe runs while the registry is built; `execute` collects it

    resume_dir = args.resume if isinstance(args.resume, str) else None
    if args.resume is True and not args.out:
        raise UsageError("--resume without a directory needs --out RUN_DIR")
    if resume_dir and args.out and Path(resume_dir).resolve() != Path(args.out).resolve():
        raise UsageError(f"--resume {resume_dir} and --out {args.out} name different directories")
    out = Path(resume_dir or args.out) if (resume_dir or args.out) else None
    if resume_dir and not args.suite:
        import dataclasses

        config, _ = load_resume_config(Path(resume_dir))
        if args.workers is not None:
            config = dataclasses.replace(config, workers=args.workers)
        registry = build_registry(config.plugins)
    else:
        config, registry = config_from_args(args)
    if args.require_unprivileged:
        refuse_privileged(config, registry)
    return execute(args.argv, config, registry, out, resume=args.resume is not None, progress=not args.no_progress)


def refuse_privileged(config: RunConfig, registry: Registry) -> None:
    """`--require-unprivileged`: one line naming what reads the simulator, raised before anything is written."""
    from harness.api.session import check_backbone
    from harness.pipeline.config import resolve

    resolved = resolve(config, registry)
    check_backbone(resolved)
    backbone = resolved.backbone_entry.cls(resolved.backbone_params)
    if backbone.spec().privileged:
        raise UsageError(f"--require-unprivileged: backbone {config.backbone} is privileged (it reads the simulator); "
                         "run a backbone that reads cameras and proprio, or drop --require-unprivileged")
    guard = resolved.guard_entry
    if guard is not None and guard.cls.declares_privileged(resolved.guard_params):
        label = guard.cls.record_label(resolved.guard_params)
        raise UsageError(f"--require-unprivileged: guard {label} is privileged (it reads the simulator); choose a "
                         "non-privileged guard or selector, or drop --require-unprivileged")
