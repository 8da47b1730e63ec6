"""Errors the command line turns into one line and an exit code.

`UsageError` is for input the user can fix (an unknown name, a malformed range, a bad option): the CLI prints its
message on one line and exits 2 before anything is written. Anything else that escapes is a bug in the harness.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class UsageError(Exception):
    """Bad user input; the message names the problem and the fix."""

    exit_code = 2


def did_you_mean(value: str, choices: Iterable[str]) -> str:
    """Return ' Did you mean 'x'?' for the closest choice, or '' when nothing is close."""
    close = difflib.get_close_matches(value, list(choices), n=1, cutoff=0.6)
    return f" Did you mean '{close[0]}'?" if close else ""


def unknown_choice(kind: str, value: str, choices: Iterable[str]) -> UsageError:
    """The standard error for an unknown name: lists what is valid and suggests the closest."""
    ordered = sorted(set(choices))
    return UsageError(
        f"unknown {kind} '{value}'.{did_you_mean(value, ordered)} Valid {kind}s: {', '.join(ordered)}"
    )
