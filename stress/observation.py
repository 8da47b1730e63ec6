"""Observation-channel faults: pixel Gaussian noise, blur, brightness/contrast, fog, proprio noise.

Image stressors act on the camera chosen with `camera=agentview|robot0_eye_in_hand|both` (default agentview, as
LIBERO-Plus corrupts only the agentview image; the wrist view often carries a policy, so choose it explicitly).
They only see the cameras the backbone reads: a backbone without cameras (scripted, zero, random) is untouched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.interfaces.backbone import Observation
from harness.interfaces.params import param
from harness.interfaces.policy import Query
from harness.infra.proprio import proprio_from_robot
from harness.interfaces.stressor import ObservationStressor, severity_table
from harness.stress.observation_common import ImageStressor, camera_param, to_uint8
from harness.stress.sim_common import axis_angle_quat, quat_mul


@dataclass(frozen=True)
class PixelNoiseParams:
    std: float = param(10.0, lo=0.0, hi=128.0, help="standard deviation in 8-bit levels (0-255)")
    camera: str = camera_param()


class PixelNoise(ImageStressor):
    """Sensor noise: independent zero-mean Gaussian noise on every pixel and channel, rounded and clipped to
    0..255 (clipping makes the measured deviation smaller near black and white). Fresh per (step, query).

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | std (levels) | 0 | 5 | 10 | 20 | 35 | 50 |
    """

    name = "obs-noise"
    version = "1.0"
    summary = "Gaussian pixel noise on a chosen camera"
    Params = PixelNoiseParams
    severities = severity_table(std=(0.0, 5.0, 10.0, 20.0, 35.0, 50.0))

    def is_identity(self) -> bool:
        return self.params.std == 0.0

    def corrupt(self, image, rng):
        noise = rng.standard_normal(image.shape, dtype=np.float32) * np.float32(self.params.std)
        return to_uint8(image.astype(np.float32) + noise)


@dataclass(frozen=True)
class BlurParams:
    sigma: float = param(1.0, lo=0.0, hi=10.0, help="Gaussian blur sigma in pixels (of the 256x256 frame)")
    camera: str = camera_param()


class Blur(ImageStressor):
    """Defocus: a Gaussian blur of the frame (per channel, edges reflected). Deterministic.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | sigma (px) | 0 | 0.5 | 1 | 2 | 3 | 5 |
    """

    name = "obs-blur"
    version = "1.0"
    summary = "Gaussian blur on a chosen camera"
    Params = BlurParams
    severities = severity_table(sigma=(0.0, 0.5, 1.0, 2.0, 3.0, 5.0))

    def is_identity(self) -> bool:
        return self.params.sigma == 0.0

    def corrupt(self, image, rng):
        from scipy import ndimage  # imported on use: `rcrm-harness list` stays fast

        s = self.params.sigma
        return to_uint8(ndimage.gaussian_filter(image.astype(np.float32), sigma=(s, s, 0), mode="reflect"))


@dataclass(frozen=True)
class ToneParams:
    brightness: float = param(0.1, lo=-1.0, hi=1.0, help="offset added, as a fraction of 255")
    contrast: float = param(0.8, lo=0.0, hi=3.0, help="gain around the frame's mean level (1 = unchanged)")
    camera: str = camera_param()


class BrightnessContrast(ImageStressor):
    """Exposure and contrast errors: `out = (x - mean) * contrast + mean + 255 * brightness`, clipped.
    Deterministic per frame.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | brightness | 0 | 0.05 | 0.1 | 0.15 | 0.25 | 0.35 |
    | contrast | 1 | 0.9 | 0.8 | 0.7 | 0.55 | 0.4 |
    """

    name = "obs-brightness"
    version = "1.0"
    summary = "brightness offset and contrast gain on a chosen camera"
    Params = ToneParams
    severities = severity_table(
        brightness=(0.0, 0.05, 0.1, 0.15, 0.25, 0.35),
        contrast=(1.0, 0.9, 0.8, 0.7, 0.55, 0.4),
    )

    def is_identity(self) -> bool:
        return self.params.brightness == 0.0 and self.params.contrast == 1.0

    def corrupt(self, image, rng):
        x = image.astype(np.float32)
        mean = x.mean(axis=(0, 1), keepdims=True)
        return to_uint8((x - mean) * self.params.contrast + mean + 255.0 * self.params.brightness)


@dataclass(frozen=True)
class FogParams:
    density: float = param(0.3, lo=0.0, hi=1.0, help="blend weight of the fog colour (0 = clear, 1 = opaque)")
    level: float = param(200.0, lo=0.0, hi=255.0, help="grey level of the fog")
    camera: str = camera_param()


class Fog(ImageStressor):
    """Haze: every pixel blended toward a uniform grey, `out = (1 - density) * x + density * level`.
    Deterministic.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | density | 0 | 0.1 | 0.2 | 0.35 | 0.5 | 0.65 |
    """

    name = "obs-fog"
    version = "1.0"
    summary = "uniform haze on a chosen camera"
    Params = FogParams
    severities = severity_table(density=(0.0, 0.1, 0.2, 0.35, 0.5, 0.65))

    def is_identity(self) -> bool:
        return self.params.density == 0.0

    def corrupt(self, image, rng):
        d = np.float32(self.params.density)
        return to_uint8((1 - d) * image.astype(np.float32) + d * np.float32(self.params.level))


@dataclass(frozen=True)
class ProprioNoiseParams:
    pos_std: float = param(0.005, lo=0.0, hi=0.1, help="end-effector position noise (m)")
    rot_std: float = param(0.02, lo=0.0, hi=0.5, help="end-effector orientation noise (rad, per rotation axis)")
    gripper_std: float = param(0.001, lo=0.0, hi=0.02, help="gripper finger position noise (m)")
    joint_std: float = param(0.01, lo=0.0, hi=0.5, help="arm joint position noise (rad)")


class ProprioNoise(ObservationStressor):
    """Noisy proprioception: Gaussian noise on the robot state a backbone reads (end-effector position, a small
    random rotation of the end-effector quaternion, gripper and joint positions). The 8-D `proprio` vector is
    recomputed from the noisy state, so the two views stay consistent. Privileged simulator state is untouched.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | pos_std (m) | 0 | 0.002 | 0.005 | 0.01 | 0.02 | 0.04 |
    | rot_std (rad) | 0 | 0.01 | 0.02 | 0.05 | 0.1 | 0.2 |
    | gripper_std (m) | 0 | 0.0005 | 0.001 | 0.002 | 0.004 | 0.008 |
    | joint_std (rad) | 0 | 0.005 | 0.01 | 0.02 | 0.05 | 0.1 |
    """

    name = "proprio-noise"
    version = "1.0"
    touches = frozenset({"proprio"})  # robot-state readings and the proprio vector; privileged state is untouched
    summary = "Gaussian noise on end-effector pose, gripper and joint readings"
    Params = ProprioNoiseParams
    severities = severity_table(
        pos_std=(0.0, 0.002, 0.005, 0.01, 0.02, 0.04),
        rot_std=(0.0, 0.01, 0.02, 0.05, 0.1, 0.2),
        gripper_std=(0.0, 0.0005, 0.001, 0.002, 0.004, 0.008),
        joint_std=(0.0, 0.005, 0.01, 0.02, 0.05, 0.1),
    )

    def observation(self, obs: Observation, rng: np.random.Generator, query: Query) -> Observation:
        p = self.params
        if p.pos_std == p.rot_std == p.gripper_std == p.joint_std == 0.0:
            return obs
        robot = {k: np.array(v, dtype=np.float64, copy=True) for k, v in obs.robot.items()}
        # Fixed draw layout (3 + 3 + 2 + 7), whatever is present, so each part's noise is stable.
        z = rng.standard_normal(15)
        if "robot0_eef_pos" in robot:
            robot["robot0_eef_pos"] = robot["robot0_eef_pos"] + p.pos_std * z[0:3]
        if "robot0_eef_quat" in robot and p.rot_std:
            rotvec = p.rot_std * z[3:6]
            angle = float(np.linalg.norm(rotvec))
            wxyz = np.roll(robot["robot0_eef_quat"], 1)  # robosuite stores (x, y, z, w)
            turned = quat_mul(axis_angle_quat(rotvec / angle, angle), wxyz) if angle else wxyz
            robot["robot0_eef_quat"] = np.roll(turned / np.linalg.norm(turned), -1)
        if "robot0_gripper_qpos" in robot:
            g = robot["robot0_gripper_qpos"]
            robot["robot0_gripper_qpos"] = g + p.gripper_std * z[6 : 6 + len(g)]
        if "robot0_joint_pos" in robot:
            q = robot["robot0_joint_pos"]
            robot["robot0_joint_pos"] = q + p.joint_std * z[8 : 8 + len(q)]
        try:
            proprio = proprio_from_robot(robot)
        except KeyError:
            proprio = np.array(obs.proprio, copy=True)
        self.note("noised" if query.number == 0 else "noised@requery", query.step)
        return obs.replace(robot=robot, proprio=proprio)
