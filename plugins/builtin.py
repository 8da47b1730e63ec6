"""Registers the built-in backbones through the same entry-point group a third party uses."""

from __future__ import annotations

from harness.hookspecs import hookimpl
from harness.remote import RemoteBackbone
from plugins.baselines import RandomActions, Zero
# Learned policies: these modules import no torch until a backbone is loaded, so `list` stays fast without extras.
from plugins.lerobot import LeRobotPolicy
from plugins.openvla_oft import OpenVLAOFT
from plugins.replay import Replay
from plugins.scripted import Scripted


@hookimpl
def register_backbones(register) -> None:
    register(Scripted)
    register(Zero)
    register(RandomActions)
    register(Replay)
    register(LeRobotPolicy)
    register(OpenVLAOFT)
    register(RemoteBackbone)
