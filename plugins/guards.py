"""Registers the built-in guards, and RCRM-Guard's own command (`rest`, its ReST loop)."""

from __future__ import annotations

from harness.plugins.identity import IdentityGuard
from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.rest.command import RestCommand
from harness.interfaces.hookspecs import hookimpl


@hookimpl
def register_guards(register) -> None:
    register(IdentityGuard)
    register(RcrmGuard)


@hookimpl
def register_commands(register) -> None:
    register(RestCommand)
