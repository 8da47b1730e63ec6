"""The stressor interface lives in `harness.interfaces.stressor`, beside the other extension interfaces; this module keeps the
old import path working for stressor plugins written against it (`from harness.stress.base import ActionStressor`)."""

from harness.interfaces.stressor import (  # noqa: F401 - re-exported
    CHANNEL_BASES,
    CHANNELS,
    SEVERITIES,
    ActionStressor,
    InstructionStressor,
    ObservationStressor,
    SimStressor,
    Stressor,
    severity_table,
)

__all__ = ["CHANNEL_BASES", "CHANNELS", "SEVERITIES", "ActionStressor", "InstructionStressor", "ObservationStressor",
           "SimStressor", "Stressor", "severity_table"]
