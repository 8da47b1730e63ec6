"""Options shared by the commands that are an ordinary `run` underneath (`calibrate`, `demos`): they forward them
to the run parser, so each keeps the run's own default and check."""

from __future__ import annotations

import argparse
import os


def add_collection_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="override the suite's budget (default: the suite's)")
    p.add_argument("--run-dir", help="where the underlying run's records go (default: next to --out)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="OUT",
                   help="continue an interrupted run, as run's --resume: --resume OUT, or --out OUT --resume "
                        "(default: a new one; an existing --out is refused)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count)")
    p.add_argument("--episode-timeout", type=float, default=None, metavar="SECONDS",
                   help="wall-clock limit per episode (default: no limit)")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE", help="load a plugin module")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def out_to_resume(args: argparse.Namespace) -> str | None:
    """`--resume OUT` names what `--out` names, as in `run`: the output, with `args.resume` left a plain flag."""
    from harness.errors import UsageError

    if isinstance(args.resume, str):
        if args.out and os.path.abspath(args.resume) != os.path.abspath(args.out):
            raise UsageError(f"--resume {args.resume} and --out {args.out} name different files")
        args.out = args.resume
        args.resume = True
    return args.out


def forwarded_run_argv(args: argparse.Namespace) -> list[str]:
    """The shared options as `run` arguments (the seed always; the rest when given)."""
    argv = ["--seed", str(args.seed)]
    for flag, value in (("--max-steps", args.max_steps), ("--workers", args.workers),
                        ("--episode-timeout", args.episode_timeout)):
        if value is not None:
            argv += [flag, str(value)]
    for plugin in args.plugin:
        argv += ["--plugin", plugin]
    return argv


def execute_run(argv: list[str], run_dir, *, resume: bool, progress: bool):
    """Parse `argv` through the real `run` parser (so every run option keeps its own default and checks) and execute
    it into `run_dir`. Returns (exit code, config, registry)."""
    from harness.cli import build_parser, plugin_args
    from harness.commands.run import config_from_args
    from harness.session import execute

    run_args = build_parser(plugin_args(argv), argv[0]).parse_args(argv)
    run_args.argv = argv
    config, registry = config_from_args(run_args)
    code = execute(argv, config, registry, run_dir, resume=bool(resume and run_dir.exists()), progress=progress)
    return code, config, registry
