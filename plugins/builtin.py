"""Registers the built-in backbones through the same entry-point group a third party uses."""

from __future__ import annotations

from harness.interfaces.hookspecs import hookimpl
from harness.plugins.baselines import RandomActions, Zero
# Learned policies: these modules import no torch until a backbone is loaded, so `list` stays fast without extras.
from harness.plugins.lerobot import LeRobotPolicy
from harness.plugins.openpi import OpenPI
from harness.plugins.openvla_oft import OpenVLAOFT
from harness.plugins.replay import Replay
from harness.plugins.scripted import Scripted


@hookimpl
def register_backbones(register) -> None:
    register(Scripted)
    register(Zero)
    register(RandomActions)
    register(Replay)
    register(LeRobotPolicy)
    register(OpenVLAOFT)
    register(OpenPI)
