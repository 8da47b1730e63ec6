"""Plumbing of the built-in image stressors: which cameras to touch, and copy-on-write delivery of frames."""

from __future__ import annotations

import numpy as np

from harness.interfaces.backbone import CAMERAS, Observation
from harness.interfaces.params import param
from harness.interfaces.policy import Query
from harness.interfaces.reach import camera_inputs
from harness.interfaces.stressor import ObservationStressor

CAMERA_CHOICES = (*CAMERAS, "both")


def camera_param(default: str = "agentview"):
    return param(default, choices=CAMERA_CHOICES,
                 help="camera to corrupt: agentview (as LIBERO-Plus), robot0_eye_in_hand, or both")


def to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


class ImageStressor(ObservationStressor):
    """Applies `corrupt(image, rng)` to the chosen camera(s) present in the observation.

    Only cameras the backbone reads are rendered, so a camera the backbone does not look at is simply absent and
    left alone. Frames are never modified in place: the observation returned holds new arrays for the corrupted
    cameras and the original arrays for the others. Each camera gets its own keyed stream, so its noise does not
    depend on whether the other camera is read too.
    """

    @classmethod
    def changes(cls, params) -> frozenset[str]:
        return camera_inputs(CAMERAS if params.camera == "both" else (params.camera,))

    def targets(self) -> tuple[str, ...]:
        cam = self.params.camera
        return CAMERAS if cam == "both" else (cam,)

    def is_identity(self) -> bool:
        return False

    def corrupt(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def observation(self, obs: Observation, rng: np.random.Generator, query: Query) -> Observation:
        cams = [c for c in self.targets() if c in obs.images]
        if not cams or self.is_identity():
            return obs
        images = dict(obs.images)
        for cam in cams:
            src = obs.images[cam]
            out = self.corrupt(src, self.rng(query.step, query.number, cam))
            assert out is not src, "corrupt() must return a new array"
            images[cam] = out
            self.note(f"{cam}" if query.number == 0 else f"{cam}@requery", query.step)
        return obs.replace(images=images)

