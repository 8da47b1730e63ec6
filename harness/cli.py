"""The `rcrm-harness` command.

    rcrm-harness --suite spatial --stress action --guard on      # short form of `rcrm-harness run ...`
    rcrm-harness list                                            # suites, backbones, stressors, guards, plugins

Each subcommand lives in `harness/commands/<name>.py` with `add_parser(subparsers)` and `main(args) -> int`.
Bad input exits 2 with one line naming the fix; nothing is written before the input has been checked.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import harness
from harness.errors import UsageError

COMMANDS = ("run", "list", "report", "check", "compare", "calibrate", "demos", "rest", "audit", "serve")


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line and exit 2 (argparse prints usage first)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rcrm-harness",
        description="Paired guarded/unguarded evaluation of robot policies on the official LIBERO protocol.",
    )
    parser.add_argument("--version", action="version", version=f"rcrm-harness {harness.__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    for name in COMMANDS:
        module = _command_module(name)
        if module is not None:
            module.add_parser(sub)
    return parser


def _command_module(name: str):
    try:
        return importlib.import_module(f"harness.commands.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"harness.commands.{name}":
            return None
        raise


def normalize_argv(argv: list[str]) -> list[str]:
    """`rcrm-harness --suite ...` means `rcrm-harness run --suite ...`."""
    if argv and argv[0].startswith("-") and argv[0] not in ("-h", "--help", "--version"):
        return ["run", *argv]
    return argv


def main(argv: list[str] | None = None) -> int:
    argv = normalize_argv(list(sys.argv[1:] if argv is None else argv))
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not args.command:
            parser.print_help()
            return 2
        args.argv = argv
        return int(args.handler(args) or 0)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
