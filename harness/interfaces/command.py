"""The command extension kind: a plugin's own `rcrm-harness` subcommand.

Most extensions plug into a run (a backbone, a stressor, a guard, a suite). Some come with work of their own that
is no run: RCRM-Guard's ReST loop learns its channels from runs it starts itself. Such a plugin registers a
`Command` through the `register_commands` hook, and `rcrm-harness NAME` is then its command, listed by
`rcrm-harness list` with the plugin it came from. The core's own commands (`CORE_COMMANDS`) cannot be replaced.

    from harness.interfaces.command import Command

    class Fit(Command):
        name = "fit"
        version = "1.0"
        summary = "fit my guard's model from a run"

        @classmethod
        def add_parser(cls, sub):
            p = sub.add_parser(cls.name, help=cls.summary)
            p.add_argument("run")
            p.set_defaults(handler=cls.main)

        @staticmethod
        def main(args) -> int: ...
"""

from __future__ import annotations

import abc
import argparse
from typing import ClassVar

# The subcommands the core owns (`harness/commands/<name>.py`); a plugin's command may not take one of these names.
CORE_COMMANDS = ("run", "list", "report", "check", "compare", "calibrate", "demos", "audit", "serve")


class Command(abc.ABC):
    """One subcommand. `add_parser` adds it to the `rcrm-harness` subparsers and sets `handler` (args -> exit code);
    its imports of heavy modules belong in the handler, so that building the parser stays fast."""

    name: ClassVar[str]
    version: ClassVar[str]
    summary: ClassVar[str] = ""

    @classmethod
    @abc.abstractmethod
    def add_parser(cls, sub: argparse._SubParsersAction) -> None:
        """Add `cls.name` to `sub`, with `set_defaults(handler=...)`."""
