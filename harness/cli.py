"""The `rcrm-harness` command.

    rcrm-harness --suite spatial --stress action --guard on      # short form of `rcrm-harness run ...`
    rcrm-harness list                                            # suites, backbones, stressors, guards, commands, plugins

Each core subcommand lives in `harness/commands/<name>.py` with `add_parser(subparsers)` and `main(args) -> int`. A
plugin adds commands of its own through the `register_commands` hook (`harness.interfaces.command`): RCRM-Guard's `rest`.
Bad input exits 2 with one line naming the fix; nothing is written before the input has been checked.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import harness
from harness.errors import UsageError

from harness.interfaces.command import CORE_COMMANDS


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line and exit 2 (argparse prints usage first)."""

    # Plugins that failed to load: an unknown command may be one of theirs, so such an error names them.
    broken_plugins: str = ""

    def error(self, message: str) -> None:  # type: ignore[override]
        note = f" (note: {self.broken_plugins})" if self.broken_plugins and "invalid choice" in message else ""
        raise UsageError(f"{self.prog}: {message}{note} (see {self.prog} --help)")


def build_parser(plugin_args: tuple[str, ...] = (), command: str | None = None) -> argparse.ArgumentParser:
    """The core's commands, then every command a loaded plugin registers (`--plugin` modules of the command line
    included, so that a plugin tried out with `--plugin` can bring its command too). When `command` names a core
    command the plugins' commands are left out: loading every plugin would only slow `check` or `report` down."""
    parser = _Parser(
        prog="rcrm-harness",
        description="Paired guarded/unguarded evaluation of robot policies on the official LIBERO protocol.",
    )
    parser.add_argument("--version", action="version", version=f"rcrm-harness {harness.__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    for name in CORE_COMMANDS:
        module = _command_module(name)
        if module is not None:
            module.add_parser(sub)
    if command in CORE_COMMANDS or command == "--version":
        return parser
    from harness.interfaces.registry import build_registry

    registry = build_registry(plugin_args)
    failed = []
    for name in registry.names("command"):
        entry = registry.entries["command"][name]
        problem = _add_plugin_command(sub, entry.cls)
        if problem:
            failed.append(f"command '{name}' of plugin '{entry.origin.plugin}' could not add its parser: {problem}")
    parser.broken_plugins = "; ".join([p.line() for p in registry.broken()] + failed)
    return parser


def _add_plugin_command(sub: argparse._SubParsersAction, cls: type) -> str | None:
    """Add one plugin command's parser; on any failure take back everything its `add_parser` added (names, aliases,
    help lines), so a broken plugin leaves neither a listed command nor one that parses to no handler."""
    names, helps = set(sub.choices), len(sub._choices_actions)
    try:
        cls.add_parser(sub)
        added = sub.choices.get(cls.name)
        if added is None or any(sub.choices[n] is not added for n in set(sub.choices) - names):  # alias: same parser
            raise TypeError(f"add_parser must add the parser '{cls.name}' (and only its aliases)")
        if not callable(added.get_default("handler")):
            raise TypeError("add_parser must set_defaults(handler=...) to a callable")
        if "--plugin" not in added._option_string_actions:
            # The line that named a `--plugin` module to bring this command must also parse under it.
            added.add_argument("--plugin", action="append", default=[], metavar="MODULE", help="load a plugin module")
        return None
    except Exception as exc:  # noqa: BLE001 - a plugin's broken parser must not take the other commands down
        for new in set(sub.choices) - names:
            del sub.choices[new]
        del sub._choices_actions[helps:]
        return f"{type(exc).__name__}: {exc}"


def plugin_args(argv: list[str]) -> tuple[str, ...]:
    """The `--plugin MODULE` / `--plugin=MODULE` values of a command line, read before it is parsed.

    argparse also accepts a unique abbreviation (`--plug MODULE`); no other option of ours starts with `--pl`, so
    any `--pl...` prefix of `--plugin` is one. Missing it would make a plugin's own command an invalid choice."""
    found = []
    for i, arg in enumerate(argv):
        option, eq, value = arg.partition("=")
        if len(option) < 4 or not "--plugin".startswith(option):
            continue
        if eq:
            found.append(value)
        elif i + 1 < len(argv):
            found.append(argv[i + 1])
    return tuple(found)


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
        parser = build_parser(plugin_args(argv), argv[0] if argv else None)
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
