"""Sim-channel scene changes in the spirit of LIBERO-Plus: camera pose and lighting.

Both edit the MuJoCo *model* through `set_model`, so the episode loop's `restore()` puts every value back when the
episode ends; the next episode on the same env starts unperturbed whatever the reset does. They change only what
cameras see: a backbone that reads no camera (the privileged scripted expert) is unaffected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.interfaces.backbone import CAMERAS
from harness.interfaces.params import param
from harness.interfaces.reach import camera_inputs
from harness.interfaces.stressor import severity_table
from harness.stress.sim_common import RecordingSimStressor, axis_angle_quat, object_id, quat_mul, rotate, unit_vector


@dataclass(frozen=True)
class CameraShiftParams:
    shift: float = param(0.03, lo=0.0, hi=0.3, help="camera translation (m), in a random direction per episode")
    rotate: float = param(3.0, lo=0.0, hi=45.0, help="camera rotation (degrees) about a random axis per episode")
    camera: str = param("agentview", choices=(*CAMERAS, "both"), help="camera(s) to move")


class CameraShift(RecordingSimStressor):
    """Camera pose shift: each chosen camera is translated by exactly `shift` metres in a random direction and
    rotated by exactly `rotate` degrees about a random axis (both in the camera's parent frame, drawn per episode,
    the same in both arms of a pair). The wrist camera moves relative to the hand.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | shift (m) | 0 | 0.01 | 0.02 | 0.04 | 0.07 | 0.1 |
    | rotate (deg) | 0 | 1 | 2 | 4 | 7 | 10 |
    """

    name = "sim-camera"
    version = "1.0"
    summary = "camera pose shift (translation and rotation) at reset"
    Params = CameraShiftParams

    @classmethod
    def changes(cls, params) -> frozenset[str]:
        # Only what the moved camera(s) see changes; the world does not.
        return camera_inputs(CAMERAS if params.camera == "both" else (params.camera,))
    severities = severity_table(shift=(0.0, 0.01, 0.02, 0.04, 0.07, 0.1), rotate=(0.0, 1.0, 2.0, 4.0, 7.0, 10.0))

    def apply(self, sim, rng):
        p = self.params
        if p.shift == 0.0 and p.rotate == 0.0:
            return
        model = sim.model
        cams = CAMERAS if p.camera == "both" else (p.camera,)
        for cam in cams:
            i = object_id(model, "camera", cam)
            direction, axis = unit_vector(rng), unit_vector(rng)
            delta = p.shift * direction
            turn = axis_angle_quat(axis, np.deg2rad(p.rotate))
            self.set_model(model.cam_pos, i, model.cam_pos[i] + delta)
            self.set_model(model.cam_quat, i, quat_mul(turn, np.asarray(model.cam_quat[i], dtype=np.float64)))
            self.applied[cam] = {"translation": delta, "rotation_axis": axis, "rotation_deg": p.rotate}
            self.note("camera_moved")


@dataclass(frozen=True)
class LightParams:
    intensity: float = param(0.6, lo=0.0, hi=3.0, help="factor on every light's diffuse and specular colour")
    tilt: float = param(15.0, lo=0.0, hi=90.0, help="tilt of every light's direction (degrees), random azimuth")


class LightChange(RecordingSimStressor):
    """Lighting change: every scene light's diffuse and specular colour is multiplied by `intensity` (below 1:
    dimmer) and its direction is tilted by exactly `tilt` degrees about a random axis perpendicular to it (drawn
    per episode, the same in both arms).

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | intensity | 1 | 0.85 | 0.7 | 0.55 | 0.4 | 0.25 |
    | tilt (deg) | 0 | 5 | 10 | 20 | 30 | 45 |
    """

    name = "sim-light"
    version = "1.0"
    summary = "light intensity and direction change at reset"
    Params = LightParams
    touches = frozenset({"camera"})  # lights change every camera's image, not the physics
    severities = severity_table(intensity=(1.0, 0.85, 0.7, 0.55, 0.4, 0.25), tilt=(0.0, 5.0, 10.0, 20.0, 30.0, 45.0))

    def apply(self, sim, rng):
        p = self.params
        if p.intensity == 1.0 and p.tilt == 0.0:
            return
        model = sim.model
        for i in range(model.nlight):
            self.set_model(model.light_diffuse, i, model.light_diffuse[i] * p.intensity)
            self.set_model(model.light_specular, i, model.light_specular[i] * p.intensity)
            d = np.array(model.light_dir[i], dtype=np.float64)
            d /= np.linalg.norm(d)
            axis = np.cross(d, unit_vector(rng))
            axis /= np.linalg.norm(axis)
            new_dir = rotate(d, axis, np.deg2rad(p.tilt))
            self.set_model(model.light_dir, i, new_dir)
            self.applied[f"light{i}"] = {"direction": new_dir, "intensity": p.intensity}
            self.note("light_changed")
