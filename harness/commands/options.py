"""The run options, declared once for every command that runs episodes (`run`, `calibrate`, `demos`, and a plugin's
command such as RCRM-Guard's `rest`), and read back as `RunValues` (`harness.api.build`), so that each option has
one name, one default and one check wherever it appears. A command adds the groups it lets the user choose and
fixes the rest in code (`calibrate` runs no stress; `demos` no guard):

    add_run_options(p, init_default="fresh:10", stress=False, guard=False)
    values = run_values(args).but(guard=cls.name, guard_opts=...)
"""

from __future__ import annotations

import argparse
import os
from dataclasses import fields

from harness.api.build import RunValues
from harness.pipeline.config import RENDER_MODES
from harness.pipeline.shared_model import MODEL_COPIES

# option dest -> RunValues field, where the two names differ (a repeatable option is named for one value)
_FIELD_OF = {"backbone_opt": "backbone_opts", "stress_opt": "stress_opts", "guard_opt": "guard_opts",
             "plugin": "plugins"}


def add_run_options(p: argparse.ArgumentParser, *, init_default: str | None = None, episodes: bool = False,
                    stress: bool = True, guard: bool = True) -> None:
    """Episodes (suite, tasks, init states), backbone, stress and guard when asked for, and how the episodes run."""
    add_episode_options(p, init_default=init_default, episodes=episodes)
    add_backbone_options(p)
    if stress:
        add_stress_options(p)
    if guard:
        add_guard_options(p)
    add_execution_options(p)


def add_episode_options(p: argparse.ArgumentParser, *, init_default: str | None, episodes: bool) -> None:
    p.add_argument("--suite", help="suite name or alias, required: spatial, object, goal, 10/long, 90, ... (see list)")
    p.add_argument("--tasks", help="task indices, e.g. 0,3,5-9 (default: all)")
    init_help = ("init-state indices, e.g. 40-49, or fresh:N[@SEED], N fresh seeded placements per task that the "
                 "official evaluation never uses (see harness/infra/init_source.py); default: "
                 + (init_default or "all 50"))
    if episodes:
        g = p.add_mutually_exclusive_group()
        g.add_argument("--episodes", type=int, help="init states 0..N-1 per task (default: all 50)")
        g.add_argument("--init", default=init_default, help=init_help)
    else:
        p.add_argument("--init", default=init_default, help=init_help)


def add_backbone_options(p: argparse.ArgumentParser, *, required: bool = False, help: str | None = None) -> None:
    """`--backbone` and `--backbone-opt`, for every command that loads a backbone (`serve` requires one)."""
    p.add_argument("--backbone", required=required, default=None if required else RunValues.backbone,
                   help=help or f"backbone name (default: {RunValues.backbone})")
    p.add_argument("--backbone-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="backbone option (repeatable; default: none; `list --params` shows each)")


def add_stress_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stress", default="none", help="stressors, comma-separated (default: none)")
    p.add_argument("--severity", help="severity 0..5, or a sweep like 1-5 (default: each stressor's default)")
    p.add_argument("--stress-opt", action="append", default=[], metavar="STRESSOR.PARAM=VALUE",
                   help="stressor parameter over its severity's value (repeatable; default: none)")


def add_guard_options(p: argparse.ArgumentParser, *, default: str | None = "off",
                      help: str = "off (unguarded arm only; the default), on (paired arms, the default guard: "
                                  "RCRM-Guard among the built-ins), or a guard name") -> None:
    p.add_argument("--guard", default=default, help=help)
    p.add_argument("--guard-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="guard option (repeatable; default: none)")


def add_execution_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="run seed: keys every stress realisation (default 0)")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="override the suite's official budget (default: the suite's; short horizons for wiring "
                        "tests, not comparable)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count; with "
                   "--model-copies per-worker and a GPU backbone, the visible GPUs; 0 = in-process)")
    p.add_argument("--model-copies", choices=MODEL_COPIES, default="auto",
                   help="shared: the workers share one served model per GPU; per-worker: each loads its own; "
                   "auto (default): shared for a GPU backbone, per-worker otherwise")
    p.add_argument("--episode-timeout", type=float, default=None, metavar="SECONDS",
                   help="wall-clock limit per episode; one that runs longer is a timeout record (default: no limit)")
    p.add_argument("--retries", type=int, default=1, help="retries of an episode whose worker crashed (default 1)")
    p.add_argument("--action-bounds", choices=("pass", "fail"), default="pass",
                   help="an action outside [-1,1]: hand it to robosuite, which clips it, and count it (default, as "
                        "the official loop), or fail the episode (a departure)")
    p.add_argument("--render", choices=RENDER_MODES, default="on-demand",
                   help="render only what is read (default) or every step, as the official loop does")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="load an unpackaged plugin module (no:NAME blocks one; default: installed plugins only)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where episodes run: local worker processes (default), or Ray actors, one per worker, "
                        "fed one task's episodes at a time (same records; pip install 'rcrm-harness[ray]')")
    p.add_argument("--address", help="Ray cluster to join, e.g. ray://head:10001 or auto (with --executor ray; "
                   "default: a private Ray instance on this machine with --workers CPUs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar with ETA on stderr)")


def add_output_options(p: argparse.ArgumentParser, out_help: str) -> None:
    """`--out`, `--run-dir` and `--resume` of a command whose output is made from an underlying run."""
    p.add_argument("--out", help=out_help)
    p.add_argument("--run-dir", help="where the underlying run's records go (default: next to --out)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="OUT",
                   help="continue an interrupted run, as run's --resume: --resume OUT, or --out OUT --resume "
                        "(default: a new one; an existing --out is refused)")


def run_values(args: argparse.Namespace) -> RunValues:
    """The run options a command's parser read, as values (an option the command does not offer keeps its
    default)."""
    given = {_FIELD_OF.get(k, k): v for k, v in vars(args).items()}
    values = {f.name: given[f.name] for f in fields(RunValues) if f.name in given}
    for name in ("backbone_opts", "stress_opts", "guard_opts", "plugins"):
        if name in values:
            values[name] = tuple(values[name] or ())
    return RunValues(**values)


def out_to_resume(args: argparse.Namespace) -> str | None:
    """`--resume OUT` names what `--out` names, as in `run`: the output, with `args.resume` left a plain flag."""
    from harness.errors import UsageError

    if isinstance(args.resume, str):
        if args.out and os.path.abspath(args.resume) != os.path.abspath(args.out):
            raise UsageError(f"--resume {args.resume} and --out {args.out} name different files")
        args.out = args.resume
        args.resume = True
    return args.out
