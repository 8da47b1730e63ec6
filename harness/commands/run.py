"""`rcrm-harness run`: paired arms, records, summary."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from harness.config import RENDER_MODES, RunConfig, guard_name, parse_index_list, stress_conditions
from harness.errors import UsageError
from harness.init_source import is_fresh_spec, parse_fresh
from harness.params import split_assignments
from harness.registry import Registry, build_registry
from harness.shared_model import MODEL_COPIES, plan_workers


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run episodes (the default command)", description=__doc__)
    p.add_argument("--suite", help="suite name or alias, required: spatial, object, goal, 10/long, 90, ... (see list)")
    p.add_argument("--tasks", help="task indices, e.g. 0,3,5-9 (default: all)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--episodes", type=int, help="init states 0..N-1 per task (default: all 50)")
    g.add_argument("--init", help="init-state indices, e.g. 40-49 (default: all 50); or fresh:N[@SEED], N fresh "
                   "seeded placements per task that the official evaluation never uses (see harness/init_source.py)")
    p.add_argument("--backbone", default="scripted", help="backbone name (default: scripted)")
    p.add_argument("--backbone-opt", action="append", metavar="KEY=VALUE",
                   help="backbone option (repeatable; default: none; `list --params` shows each)")
    p.add_argument("--stress", default="none", help="stressors, comma-separated (default: none)")
    p.add_argument("--severity", help="severity 0..5, or a sweep like 1-5 (default: each stressor's default)")
    p.add_argument("--stress-opt", action="append", metavar="STRESSOR.PARAM=VALUE",
                   help="stressor parameter over its severity's value (repeatable; default: none)")
    p.add_argument("--guard", default="off",
                   help="off (unguarded arm only; the default), on (paired arms, RCRM-Guard), or a guard name")
    p.add_argument("--guard-opt", action="append", metavar="KEY=VALUE", help="guard option (repeatable; default: none)")
    p.add_argument("--calibration", metavar="FILE", help="RCRM-Guard calibration file written by `rcrm-harness calibrate`; default: "
                   "the one shipped for the backbone and suite if any (scripted on spatial), `none` for none")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="override the suite's official budget (default: the suite's; short horizons for wiring "
                        "tests, not comparable)")
    p.add_argument("--seed", type=int, default=0, help="run seed: keys every stress realisation (default 0)")
    p.add_argument("--out", metavar="RUN_DIR", help="run directory (default: results/<run-id>)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR (or in --out): skip episodes whose record exists (default: a "
                        "new run, into an empty --out)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count; with "
                   "--model-copies per-worker and a GPU backbone, the visible GPUs; 0 = in-process)")
    p.add_argument("--model-copies", choices=MODEL_COPIES, default="auto",
                   help="shared: the workers share one served model per GPU; per-worker: each loads its own; "
                   "auto (default): shared for a GPU backbone, per-worker otherwise")
    p.add_argument("--only-arm", choices=("guarded",), default=None,
                   help="run the guarded arm alone (no paired statistics): what `rest` collects with, or a guard "
                   "re-measured against an earlier run's unguarded records (default: both arms)")
    p.add_argument("--episode-timeout", type=float, default=None, metavar="SECONDS",
                   help="wall-clock limit per episode; one that runs longer is a timeout record (default: no limit)")
    p.add_argument("--retries", type=int, default=1, help="retries of an episode whose worker crashed (default 1)")
    p.add_argument("--action-bounds", choices=("pass", "fail"), default="pass",
                   help="an action outside [-1,1]: hand it to robosuite, which clips it, and count it (default, as "
                        "the official loop), or fail the episode (a departure)")
    p.add_argument("--render", choices=RENDER_MODES, default="on-demand",
                   help="render only what is read (default) or every step, as the official loop does")
    p.add_argument("--save-trajectories", action="store_true", help="write executed and proposed actions (.npz; default: off)")
    p.add_argument("--video", type=int, default=0, metavar="N", help="MP4s of the first N episodes per arm in each stress condition (default 0: none)")
    p.add_argument("--demo-frames", type=int, default=None, metavar="SIZE",
                   help="keep every step's frames (both cameras, SIZE x SIZE; 0 = native 256), state and executed "
                        "action in RUN_DIR/demos/ (what `rcrm-harness demos` exports); renders every step (default: off)")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="load an unpackaged plugin module (no:NAME blocks one; default: installed plugins only)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where episodes run: local worker processes (default), or Ray actors, one per worker, "
                        "fed one task's episodes at a time (same records; pip install 'rcrm-harness[ray]')")
    p.add_argument("--address", help="Ray cluster to join, e.g. ray://head:10001 or auto (with --executor ray; "
                   "default: a private Ray instance on this machine with --workers CPUs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar with ETA on stderr)")
    p.add_argument("--require-unprivileged", action="store_true",
                   help="refuse, before anything is written, a backbone or guard that reads the simulator (a "
                   "privileged expert or selector): for runs whose claim is what a deployed robot could do "
                   "(default: privileged ones run, and their records say so)")
    p.set_defaults(handler=main)


def config_from_args(args: argparse.Namespace) -> tuple[RunConfig, object]:
    registry = build_registry(tuple(args.plugin))
    named = set(args.plugin)
    for status in registry.broken():
        if status.name in named:
            # The user asked for this plugin by name: running without it would be a different experiment.
            raise UsageError(status.line())
    if not args.suite:
        raise UsageError("--suite is required (e.g. --suite spatial; `rcrm-harness list` shows all suites)")
    suite_entry = registry.get("suite", args.suite)
    suite = suite_entry.cls()
    n_tasks = suite.task_count()
    tasks = parse_index_list(args.tasks, what="tasks", upper=n_tasks) if args.tasks else list(range(n_tasks))
    per_task = suite.init_states_per_task
    init_source, init_seed = "official", None
    if is_fresh_spec(args.init):
        if not suite.fresh_placements:
            raise UsageError(f"--init {args.init}: suite {suite.name} cannot sample fresh placements; give indices")
        count, init_seed = parse_fresh(args.init)
        inits, init_source = list(range(count)), "fresh"
    elif args.episodes is not None:
        if not 1 <= args.episodes <= per_task:
            raise UsageError(f"--episodes {args.episodes}: must be in 1..{per_task} (each task has {per_task} init states)")
        inits = list(range(args.episodes))
    elif args.init:
        inits = parse_index_list(args.init, what="init", upper=per_task)
    else:
        inits = list(range(per_task))
    if args.workers is not None and args.workers < 0:
        raise UsageError(f"--workers {args.workers}: must be >= 0")
    if args.retries < 0:
        raise UsageError(f"--retries {args.retries}: must be >= 0")
    if args.episode_timeout is not None and args.episode_timeout <= 0:
        raise UsageError(f"--episode-timeout {args.episode_timeout}: must be > 0")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError(f"--max-steps {args.max_steps}: must be >= 1")
    if args.video < 0:
        raise UsageError(f"--video {args.video}: must be >= 0")
    if args.demo_frames is not None:
        from harness.frames import check_resize

        try:
            check_resize(args.demo_frames)
        except ValueError as exc:
            raise UsageError(f"--demo-frames {args.demo_frames}: {str(exc).split(': ', 1)[1]}") from None
    if args.address and args.executor != "ray":
        raise UsageError("--address needs --executor ray")
    conditions = stress_conditions(
        args.stress, args.severity, split_assignments(args.stress_opt, flag="--stress-opt"), registry
    )
    guard = guard_name(args.guard, registry)
    if args.calibration not in (None, "none") and not (guard and registry.get("guard", guard).cls.uses_calibration):
        raise UsageError(f"--calibration {args.calibration}: " + (
            f"guard {guard} does not use a calibration file; drop --calibration" if guard else
            "there is no guard to calibrate (--guard off); add --guard on, or drop --calibration"))
    if args.only_arm and guard is None:
        raise UsageError(f"--only-arm {args.only_arm} needs a guard: add --guard on (or a guard name)")
    backbone_opts = tuple(sorted(split_assignments(args.backbone_opt, flag="--backbone-opt").items()))
    guard_opts = tuple(sorted(split_assignments(args.guard_opt, flag="--guard-opt").items()))
    config = RunConfig(
        suite=suite_entry.name,
        tasks=tuple(tasks),
        inits=tuple(inits),
        backbone=args.backbone,
        backbone_opts=backbone_opts,
        conditions=conditions,
        guard=guard,
        guard_opts=guard_opts,
        calibration=calibration_for(args.calibration, args.backbone, backbone_opts, suite_entry.name, guard,
                                    dict(guard_opts), registry),
        seed=args.seed,
        workers=0 if args.workers is None else args.workers,  # settled by plan_workers below
        episode_timeout=args.episode_timeout,
        retries=args.retries,
        action_bounds=args.action_bounds,
        render=args.render,
        save_trajectories=args.save_trajectories,
        video=args.video,
        demo_frames=args.demo_frames,
        plugins=tuple(args.plugin),
        executor=args.executor,
        address=args.address,
        max_steps=args.max_steps,
        init_source=init_source,
        init_seed=init_seed,
        model_copies=args.model_copies,
        only_arm=args.only_arm,
    )
    return plan_workers(config, registry, args.workers), registry


def calibration_for(choice: str | None, backbone: str, backbone_opts: tuple, suite: str, guard: str | None,
                    guard_opts: dict[str, str], registry: Registry) -> str | None:
    """`--calibration FILE`, `none`, or (not given) the guard's default for this backbone and suite, if any."""
    if choice == "none":
        return None
    if choice:
        return os.path.abspath(choice)
    if guard is None:
        return None
    cls = registry.get("guard", guard).cls
    return cls.default_calibration(guard_opts, backbone, backbone_opts, suite) if cls.uses_calibration else None


def main(args: argparse.Namespace) -> int:
    from harness.gl import start_probe
    from harness.session import execute, load_resume_config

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
    from harness.config import resolve
    from harness.session import check_backbone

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
