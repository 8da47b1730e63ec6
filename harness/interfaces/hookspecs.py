"""Hook specifications of rcrm-harness: the whole plugin contract, one hook per extension kind (a run's four, and commands).

A plugin is a module (or object) with functions marked `@hookimpl`, listed under the entry-point group
`rcrm_harness` of its distribution:

    # pyproject.toml of a third-party package
    [project.entry-points.rcrm_harness]
    my_stressors = "my_package.plugin"

    # my_package/plugin.py
    from harness.interfaces.hookspecs import hookimpl

    @hookimpl
    def register_stressors(register):
        register(MyStressor)

Our own built-ins are registered through the same group in rcrm-harness's `pyproject.toml`; nothing is special
about them. Each hook receives a `register` callback and calls it once per class. The core checks every class as it
arrives (name, version, parameters, kind-specific declarations) and remembers which plugin sent it; a malformed class
or a duplicate name is reported against that plugin without stopping the others.

Hooks are called with keyword arguments only; an implementation may accept a subset of a spec's arguments, so a
spec can grow without breaking old plugins.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

PROJECT = "rcrm_harness"
ENTRY_POINT_GROUP = "rcrm_harness"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

Register = Callable[[type[Any]], None]


@hookspec
def register_backbones(register: Register) -> None:
    """Register backbone classes (subclasses of `harness.interfaces.backbone.Backbone`).

    Called once when the registry is built, before any run. `register(cls)` checks that `cls` has a `name`
    (lower-case letters, digits, `-`, `_`), a `version`, a frozen-dataclass `Params` whose defaults respect their
    own ranges, and implements `spec()` and `act()`. Heavy imports (torch, transformers) belong in `load()`, not at
    module import, so that `rcrm-harness list` stays fast and works without the extra installed.
    """


@hookspec
def register_stressors(register: Register) -> None:
    """Register stressor classes (subclasses of one channel base in `harness.interfaces.stressor`).

    Besides name, version and `Params`, a stressor declares `severities`: a table mapping each level 0..5 to
    parameter values, with level 0 the identity. The registry parses every level through `Params`, so a table that
    names an unknown parameter or breaks a range is rejected when the plugin loads, not in the middle of a run.
    """


@hookspec
def register_guards(register: Register) -> None:
    """Register guard classes (subclasses of `harness.interfaces.guard.Guard`).

    A guard that reads privileged simulator state must say so (`privileged = True`); the records then say it too.
    """


@hookspec
def register_suites(register: Register) -> None:
    """Register suite classes (subclasses of `harness.interfaces.suite.Suite`).

    A suite declares its name, short aliases, `max_steps`, the number of init states per task, and makes one
    environment per task. Aliases share the name space of suite names; a clash is an error naming both origins.
    """


@hookspec
def register_commands(register: Register) -> None:
    """Register subcommands of `rcrm-harness` (subclasses of `harness.interfaces.command.Command`).

    For work of a plugin's own that is not a run (RCRM-Guard's ReST loop). The parser is built from the registry, so
    `rcrm-harness NAME` exists exactly when the plugin that registers it loads. A name the core owns
    (`harness.interfaces.command.CORE_COMMANDS`) is refused against the plugin that offered it.
    """
