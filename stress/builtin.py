"""Registers the built-in stressors, through the same entry-point group (`rcrm_harness`) a third party uses."""

from __future__ import annotations

from harness.interfaces.hookspecs import hookimpl
from harness.stress.action import ActionBurst, ActionDrop, ActionNoise, GripperFlip
from harness.stress.action_preset import ActionPreset
from harness.stress.action_systematic import ActionBias, ActionDelay, ActionScale
from harness.stress.language import BlankInstruction, DistractorSuffix, Paraphrase
from harness.stress.observation import Blur, BrightnessContrast, Fog, PixelNoise, ProprioNoise
from harness.stress.patch import VisualPatch
from harness.stress.sim_layout import JointOffset, ObjectShift
from harness.stress.sim_scene import CameraShift, LightChange

BUILTIN_STRESSORS = (
    # action channel
    ActionPreset, ActionNoise, ActionBurst, GripperFlip, ActionBias, ActionDrop, ActionDelay, ActionScale,
    # observation channel
    PixelNoise, Blur, BrightnessContrast, Fog, ProprioNoise, VisualPatch,
    # language channel
    DistractorSuffix, Paraphrase, BlankInstruction,
    # sim channel
    CameraShift, LightChange, JointOffset, ObjectShift,
)


@hookimpl
def register_stressors(register) -> None:
    for cls in BUILTIN_STRESSORS:
        register(cls)
