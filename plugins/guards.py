"""Registers the built-in guards, RCRM-Guard's own command (`rest`, its ReST loop) and the sample guard's
(`verifier`, training its learned verifier)."""

from __future__ import annotations

from harness.plugins.identity import IdentityGuard
from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.rest.command import RestCommand
from harness.plugins.sample import SampleGuard
from harness.plugins.sample.verifier_command import VerifierCommand
from harness.interfaces.hookspecs import hookimpl


@hookimpl
def register_guards(register) -> None:
    register(IdentityGuard)
    register(RcrmGuard)
    register(SampleGuard)


@hookimpl
def register_commands(register) -> None:
    register(RestCommand)
    register(VerifierCommand)
