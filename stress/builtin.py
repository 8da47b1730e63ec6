"""Registers the built-in stressors, through the same entry-point group (`rcrm_harness`) a third party uses."""

from __future__ import annotations

from harness.hookspecs import hookimpl
from stress.action import ActionBurst, ActionDrop, ActionNoise, GripperFlip
from stress.action_preset import ActionPreset
from stress.action_systematic import ActionBias, ActionDelay, ActionScale
from stress.language import BlankInstruction, DistractorSuffix, Paraphrase
from stress.observation import Blur, BrightnessContrast, Fog, PixelNoise, ProprioNoise
from stress.patch import VisualPatch
from stress.sim_layout import JointOffset, ObjectShift
from stress.sim_scene import CameraShift, LightChange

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
