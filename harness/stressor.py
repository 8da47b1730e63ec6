"""Kept for plugins written against `harness.stressor`: the module now lives in `harness.interfaces.stressor` (the
interfaces a plugin author implements are in `harness/interfaces/`). Every name of it is importable from here."""

from harness.interfaces import stressor as _moved
from harness.interfaces.stressor import *  # noqa: F403 - the whole public surface, as before the move


def __getattr__(name: str):
    return getattr(_moved, name)
