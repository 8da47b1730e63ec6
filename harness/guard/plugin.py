"""Registers the built-in guards."""

from __future__ import annotations

from harness.guard.identity import IdentityGuard
from harness.guard.rcrm import RcrmGuard
from harness.hookspecs import hookimpl


@hookimpl
def register_guards(register) -> None:
    register(IdentityGuard)
    register(RcrmGuard)
