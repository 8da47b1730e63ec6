"""Observation-channel stressors, measured on real LIBERO frames: what changes, by how much, and never in place."""

from __future__ import annotations

import numpy as np
import pytest

from harness.interfaces.backbone import CAMERAS, DUMMY_ACTION, EpisodeContext
from harness.interfaces.params import parse_params
from harness.interfaces.policy import Query
from harness.infra.proprio import proprio_from_robot
from harness.stress.observation import Blur, BrightnessContrast, Fog, PixelNoise, ProprioNoise
from harness.stress.patch import VisualPatch

IMAGE_STRESSORS = (PixelNoise, Blur, BrightnessContrast, Fog, VisualPatch)


@pytest.fixture(scope="module")
def real_obs(spatial_suite):
    """One real observation with both 256x256 camera frames, after the official wait steps."""
    env = spatial_suite.make_env(0)
    try:
        env.prepare(CAMERAS, False)
        env.reset(spatial_suite.init_states(0)[1], 1)
        for i in range(10):
            env.step(DUMMY_ACTION, CAMERAS if i == 9 else ())
        obs = env.observation(0, CAMERAS, False)
    finally:
        env.close()
    for img in obs.images.values():
        img.setflags(write=False)  # any in-place write now raises
    return obs


def make(cls, severity=None, **overrides):
    base = parse_params(cls.Params, cls.severities[severity], owner=cls.name) if severity is not None else None
    s = cls(parse_params(cls.Params, overrides, owner=cls.name, base=base), severity=severity, run_seed=0)
    s.begin_episode(EpisodeContext("libero_spatial", 0, "t", 1, 0, "unguarded", 220))
    return s


def apply(s, obs, step=0, number=0):
    return s.stress_observation(obs, Query(step, number))


@pytest.mark.parametrize("cls", IMAGE_STRESSORS + (ProprioNoise,), ids=lambda c: c.name)
def test_inputs_untouched_and_severity_zero_is_identity(cls, real_obs):
    before = {k: v.copy() for k, v in real_obs.images.items()}
    proprio, robot = real_obs.proprio.copy(), {k: v.copy() for k, v in real_obs.robot.items()}
    out = apply(make(cls, 5), real_obs)
    for k in before:
        np.testing.assert_array_equal(real_obs.images[k], before[k])
    np.testing.assert_array_equal(real_obs.proprio, proprio)
    for k in robot:
        np.testing.assert_array_equal(real_obs.robot[k], robot[k])
    if cls is ProprioNoise:
        assert not np.array_equal(out.proprio, proprio)
    else:
        assert not np.array_equal(out.images["agentview"], before["agentview"])
        assert out.images["agentview"].dtype == np.uint8 and out.images["agentview"].shape == (256, 256, 3)
    assert apply(make(cls, 0), real_obs) is real_obs


@pytest.mark.parametrize("cls", IMAGE_STRESSORS, ids=lambda c: c.name)
def test_camera_is_chosen_explicitly(cls, real_obs):
    default = apply(make(cls, 4), real_obs)
    assert default.images["robot0_eye_in_hand"] is real_obs.images["robot0_eye_in_hand"]  # LIBERO-Plus: agentview only
    wrist = apply(make(cls, 4, camera="robot0_eye_in_hand"), real_obs)
    assert wrist.images["agentview"] is real_obs.images["agentview"]
    assert not np.array_equal(wrist.images["robot0_eye_in_hand"], real_obs.images["robot0_eye_in_hand"])
    both = apply(make(cls, 4, camera="both"), real_obs)
    assert all(not np.array_equal(both.images[c], real_obs.images[c]) for c in CAMERAS)
    # a camera the backbone does not read is not rendered, so there is nothing to corrupt
    only_wrist = real_obs.replace(images={"robot0_eye_in_hand": real_obs.images["robot0_eye_in_hand"]})
    s = make(cls, 4)
    assert apply(s, only_wrist) is only_wrist and s.report()["events"] == {}


def test_patch_changes_only_its_region(real_obs):
    s = make(VisualPatch, size=0.2, x=0.25, y=0.75, texture="solid", color="10,200,30")
    out = apply(s, real_obs).images["agentview"]
    src = real_obs.images["agentview"]
    changed = np.any(out != src, axis=2)
    rows, cols = np.nonzero(changed)
    side = round(0.2 * 256)
    assert rows.min() >= round(0.75 * 256 - side / 2) - 1 and rows.max() < round(0.75 * 256 + side / 2) + 1
    assert cols.min() >= round(0.25 * 256 - side / 2) - 1 and cols.max() < round(0.25 * 256 + side / 2) + 1
    r, c = s.region(256, 256)
    assert (r.stop - r.start, c.stop - c.start) == (side, side)
    mask = np.zeros((256, 256), dtype=bool)
    mask[r, c] = True
    np.testing.assert_array_equal(out[~mask], src[~mask])
    assert np.all(out[mask] == [10, 200, 30])
    # deterministic: the same patch at every step, query and episode
    for step, number in ((8, 0), (8, 1), (40, 0)):
        np.testing.assert_array_equal(apply(s, real_obs, step, number).images["agentview"], out)
    noise = make(VisualPatch, size=0.1, texture="noise")
    np.testing.assert_array_equal(apply(noise, real_obs).images["agentview"], apply(make(VisualPatch, size=0.1, texture="noise"), real_obs, 16).images["agentview"])


def test_pixel_noise_has_the_configured_std(real_obs):
    std = 12.0
    s = make(PixelNoise, std=std)
    out = apply(s, real_obs).images["agentview"].astype(np.float64)
    src = real_obs.images["agentview"].astype(np.float64)
    inside = (src > 5 * std) & (src < 255 - 5 * std)  # pixels that cannot clip
    assert inside.sum() > 50_000
    d = (out - src)[inside]
    # rounding to integers adds a uniform error of variance 1/12
    assert abs(d.std() - np.sqrt(std**2 + 1 / 12)) < 0.02 * std
    assert abs(d.mean()) < 0.1
    # fresh per (step, query), identical for the same key
    again = apply(s, real_obs).images["agentview"]
    np.testing.assert_array_equal(again, out.astype(np.uint8))
    assert not np.array_equal(apply(s, real_obs, 0, 1).images["agentview"], again)
    assert not np.array_equal(apply(s, real_obs, 8, 0).images["agentview"], again)


def test_blur_smooths_and_keeps_the_mean(real_obs):
    src = real_obs.images["agentview"].astype(np.float64)
    out = apply(make(Blur, sigma=2.0), real_obs).images["agentview"].astype(np.float64)

    def roughness(img):
        return np.abs(np.diff(img, axis=0)).mean() + np.abs(np.diff(img, axis=1)).mean()

    assert roughness(out) < 0.6 * roughness(src)
    assert abs(out.mean() - src.mean()) < 0.5


def test_brightness_contrast_and_fog_are_exact(real_obs):
    src = real_obs.images["agentview"].astype(np.float64)
    tone = apply(make(BrightnessContrast, brightness=0.1, contrast=0.5), real_obs).images["agentview"]
    mean = src.mean(axis=(0, 1), keepdims=True)
    expected = np.clip(np.rint((src - mean) * 0.5 + mean + 25.5), 0, 255)
    assert np.abs(tone - expected).max() <= 1
    assert abs(tone.std() - 0.5 * src.std()) < 0.02 * src.std()
    fog = apply(make(Fog, density=0.4, level=220), real_obs).images["agentview"]
    assert np.abs(fog - np.rint(0.6 * src + 0.4 * 220)).max() <= 1


def test_proprio_noise_std_and_consistency(real_obs):
    s = make(ProprioNoise, pos_std=0.01, rot_std=0.0, gripper_std=0.0, joint_std=0.02)
    outs = [apply(s, real_obs, step) for step in range(0, 4000, 8)]
    d = np.array([o.robot["robot0_eef_pos"] - real_obs.robot["robot0_eef_pos"] for o in outs])
    np.testing.assert_allclose(d.std(axis=0), 0.01, rtol=0.15)
    dj = np.array([o.robot["robot0_joint_pos"] - real_obs.robot["robot0_joint_pos"] for o in outs])
    np.testing.assert_allclose(dj.std(axis=0), 0.02, rtol=0.15)
    for o in outs[:5]:
        np.testing.assert_array_equal(o.proprio, proprio_from_robot(o.robot))  # the two views agree
        np.testing.assert_array_equal(o.robot["robot0_eef_quat"], real_obs.robot["robot0_eef_quat"])
        assert o.images is real_obs.images
    turn = make(ProprioNoise, pos_std=0.0, rot_std=0.05, gripper_std=0.0, joint_std=0.0)
    q = apply(turn, real_obs).robot["robot0_eef_quat"]
    assert abs(np.linalg.norm(q) - 1) < 1e-9
    angle = 2 * np.arccos(min(1.0, abs(float(np.dot(q, real_obs.robot["robot0_eef_quat"])))))
    assert 0 < angle < 0.5
