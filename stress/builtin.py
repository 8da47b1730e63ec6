"""Registers the built-in stressors."""

from __future__ import annotations

from harness.hookspecs import hookimpl


@hookimpl
def register_stressors(register) -> None:
    return None
