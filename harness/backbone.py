"""Kept for plugins written against `harness.backbone`: the module now lives in `harness.interfaces.backbone` (the
interfaces a plugin author implements are in `harness/interfaces/`). Every name of it is importable from here."""

from harness.interfaces import backbone as _moved
from harness.interfaces.backbone import *  # noqa: F403 - the whole public surface, as before the move


def __getattr__(name: str):
    return getattr(_moved, name)
