"""Registers the built-in backbones through the same entry-point group a third party uses."""

from __future__ import annotations

from harness.hookspecs import hookimpl
from plugins.baselines import RandomActions, Zero


@hookimpl
def register_backbones(register) -> None:
    register(Zero)
    register(RandomActions)
