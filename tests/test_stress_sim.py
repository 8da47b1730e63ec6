"""Sim-channel stressors on the real LIBERO scene: they move what they say by the configured amount, check validity,
and leave nothing behind for the next episode on the same env."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from harness.interfaces.backbone import EpisodeContext
from harness.pipeline.episode import run_episode
from harness.interfaces.params import parse_params
from harness.interfaces.policy import BackboneLayer
from harness.plugins.baselines import Zero
from harness.interfaces.params import NoParams
from harness.stress.sim_common import contact_depths, new_penetration
from harness.stress.sim_layout import JointOffset, ObjectShift
from harness.stress.sim_scene import CameraShift, LightChange

SIM_STRESSORS = (CameraShift, LightChange, JointOffset, ObjectShift)
MODEL_FIELDS = ("cam_pos", "cam_quat", "light_dir", "light_pos", "light_diffuse", "light_specular", "light_ambient",
                "body_pos", "body_quat", "geom_pos", "geom_size")


@pytest.fixture(scope="module")
def env(spatial_suite):
    e = spatial_suite.make_env(0)
    yield e
    e.close()


def context(suite, init=0, arm="unguarded", max_steps=220):
    return EpisodeContext(suite.name, 0, suite.task(0).name, init, 0, arm, max_steps)


def make(cls, suite, severity=None, init=0, arm="unguarded", **overrides):
    base = parse_params(cls.Params, cls.severities[severity], owner=cls.name) if severity is not None else None
    s = cls(parse_params(cls.Params, overrides, owner=cls.name, base=base), severity=severity, run_seed=0)
    s.begin_episode(context(suite, init, arm))
    return s


def snapshot(env) -> dict[str, np.ndarray]:
    h = env.sim_handle()
    out = {f: np.array(getattr(h.model, f), copy=True) for f in MODEL_FIELDS}
    out["qpos"] = np.array(h.data.qpos, copy=True)
    return out


def fresh(env, suite, init=0):
    env.reset(suite.init_states(0)[init], init)
    return env.sim_handle()


def cam(model, name="agentview"):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)


def quat_angle_deg(a, b) -> float:
    return float(np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(a, b)))))))


def test_camera_shift_moves_by_the_configured_amount_and_restores(env, spatial_suite):
    h = fresh(env, spatial_suite)
    i, w = cam(h.model), cam(h.model, "robot0_eye_in_hand")
    pos, quat, wrist = h.model.cam_pos[i].copy(), h.model.cam_quat[i].copy(), h.model.cam_pos[w].copy()
    s = make(CameraShift, spatial_suite, shift=0.05, rotate=6.0)
    s.apply(h, s.rng("sim"))
    assert np.linalg.norm(h.model.cam_pos[i] - pos) == pytest.approx(0.05, abs=1e-12)
    assert quat_angle_deg(h.model.cam_quat[i], quat) == pytest.approx(6.0, abs=1e-6)
    np.testing.assert_array_equal(h.model.cam_pos[w], wrist)  # only the chosen camera
    assert s.changed and s.report()["applied"]["agentview"]["rotation_deg"] == 6.0
    # the same episode in the other arm draws the same direction; another init state another one
    twin = make(CameraShift, spatial_suite, arm="guarded", shift=0.05, rotate=6.0)
    other = make(CameraShift, spatial_suite, init=5, shift=0.05, rotate=6.0)
    assert twin.rng("sim").standard_normal(3).tolist() == s.rng("sim").standard_normal(3).tolist()
    assert other.rng("sim").standard_normal(3).tolist() != s.rng("sim").standard_normal(3).tolist()
    s.restore(h)
    np.testing.assert_array_equal(h.model.cam_pos[i], pos)
    np.testing.assert_array_equal(h.model.cam_quat[i], quat)


def test_light_change_scales_and_tilts_exactly(env, spatial_suite):
    h = fresh(env, spatial_suite)
    diffuse, specular, direction = (np.array(getattr(h.model, f)) for f in ("light_diffuse", "light_specular", "light_dir"))
    assert h.model.nlight >= 1
    s = make(LightChange, spatial_suite, intensity=0.5, tilt=20.0)
    s.apply(h, s.rng("sim"))
    np.testing.assert_allclose(h.model.light_diffuse, diffuse * 0.5)
    np.testing.assert_allclose(h.model.light_specular, specular * 0.5)
    for k in range(h.model.nlight):
        d0 = direction[k] / np.linalg.norm(direction[k])
        d1 = h.model.light_dir[k]
        assert np.linalg.norm(d1) == pytest.approx(1.0)
        assert np.degrees(np.arccos(np.clip(np.dot(d0, d1), -1, 1))) == pytest.approx(20.0, abs=1e-4)
    s.restore(h)
    np.testing.assert_array_equal(h.model.light_diffuse, diffuse)
    np.testing.assert_array_equal(h.model.light_dir, direction)


def test_joint_offset_is_bounded_recorded_and_collision_free(env, spatial_suite):
    h = fresh(env, spatial_suite)
    idx = np.asarray(h.env.robots[0]._ref_joint_pos_indexes)
    before = h.data.qpos.copy()
    mujoco.mj_forward(h.model, h.data)
    depths_before = contact_depths(h.model, h.data)
    s = make(JointOffset, spatial_suite, offset=0.1)
    s.apply(h, s.rng("sim"))
    applied = np.array(s.report()["applied"]["joint_offsets"])
    moved = h.data.qpos - before
    np.testing.assert_allclose(moved[idx], applied, atol=1e-6)
    assert np.all(np.abs(applied) <= 0.1) and np.abs(applied).max() > 0.02
    np.testing.assert_array_equal(np.delete(moved, idx), 0.0)  # nothing else moved
    robot_root = {int(h.model.body_rootid[h.model.jnt_bodyid[j]]) for j in range(h.model.njnt) if h.model.jnt_qposadr[j] in idx}
    assert new_penetration(depths_before, contact_depths(h.model, h.data), robot_root, 0.001) is None


def test_object_shift_moves_each_object_by_the_configured_amount(env, spatial_suite):
    h = fresh(env, spatial_suite, init=4)
    s = make(ObjectShift, spatial_suite, init=4, shift=0.03)
    bodies = {n: mujoco.mj_name2id(h.model, mujoco.mjtObj.mjOBJ_BODY, o.root_body) for n, o in h.env.objects_dict.items()}
    mujoco.mj_forward(h.model, h.data)
    start = {n: h.data.xpos[b].copy() for n, b in bodies.items()}
    s.apply(h, s.rng("sim"))
    report = s.report()
    assert report["events"] == {"applied": 1}, report
    mujoco.mj_forward(h.model, h.data)
    for n, b in bodies.items():
        delta = h.data.xpos[b] - start[n]
        assert np.linalg.norm(delta[:2]) == pytest.approx(0.03, abs=1e-9), n
        assert delta[2] == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(report["applied"]["object_shifts"][n], delta[:2], atol=1e-6)
    assert not h.env._check_success()


def test_object_shift_rejects_a_start_where_the_goal_already_holds(env, spatial_suite):
    h = fresh(env, spatial_suite)
    m, d, e = h.model, h.data, h.env

    def adr(name):
        return m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, e.objects_dict[name].joints[0])]

    bowl, plate = adr("akita_black_bowl_1"), adr("plate_1")
    d.qpos[bowl : bowl + 3] = d.qpos[plate : plate + 3]  # the bowl already on the plate
    mujoco.mj_forward(m, d)
    assert e._check_success()
    staged = d.qpos.copy()
    s = make(ObjectShift, spatial_suite, shift=0.002, objects="interest", tries=5, max_penetration=0.05)
    s.apply(h, s.rng("sim"))
    report = s.report()
    assert report["events"] == {"rejected": 1}
    assert "task already satisfied" in report["applied"]["rejected"]
    np.testing.assert_array_equal(d.qpos, staged)  # a rejected stressor leaves the scene as it found it


def test_penetration_check_sees_objects_pushed_into_each_other(env, spatial_suite):
    h = fresh(env, spatial_suite)
    m, d, e = h.model, h.data, h.env
    j1 = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, e.objects_dict["akita_black_bowl_1"].joints[0])]
    j2 = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, e.objects_dict["akita_black_bowl_2"].joints[0])]
    mujoco.mj_forward(m, d)
    before = contact_depths(m, d)
    d.qpos[j1 : j1 + 3] = d.qpos[j2 : j2 + 3] + [0.01, 0.0, 0.0]
    mujoco.mj_forward(m, d)
    root = int(m.body_rootid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, e.objects_dict["akita_black_bowl_1"].root_body)])
    worst = new_penetration(before, contact_depths(m, d), {root}, 0.001)
    assert worst is not None and worst[1] > 0.001


@pytest.mark.parametrize("cls", SIM_STRESSORS, ids=lambda c: c.name)
def test_severity_zero_changes_nothing(cls, env, spatial_suite):
    h = fresh(env, spatial_suite)
    before = snapshot(env)
    s = make(cls, spatial_suite, 0)
    s.apply(h, s.rng("sim"))
    after = snapshot(env)
    for k in before:
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)
    assert not s.changed


def test_next_episode_on_the_same_env_starts_unperturbed(env, spatial_suite):
    fresh(env, spatial_suite, init=3)
    pristine = snapshot(env)
    stressors = [make(cls, spatial_suite, 5, init=3) for cls in SIM_STRESSORS]
    zero = Zero(NoParams())
    out = run_episode(env, BackboneLayer(zero), context(spatial_suite, 3, max_steps=4), spatial_suite.init_states(0)[3],
                      "task", zero.spec(), sim_stressors=stressors)
    assert out.error is None, out.error
    assert [r["name"] for r in out.stress] == [c.name for c in SIM_STRESSORS]
    assert all(r["events"] for r in out.stress)
    # the episode loop restored the model edits already (whatever the next reset does) ...
    h = env.sim_handle()
    for f in ("cam_pos", "cam_quat", "light_dir", "light_diffuse", "light_specular"):
        np.testing.assert_array_equal(getattr(h.model, f), pristine[f], err_msg=f)
    # ... and the next episode starts exactly where it would have without the stress
    fresh(env, spatial_suite, init=3)
    again = snapshot(env)
    for k in pristine:
        np.testing.assert_array_equal(again[k], pristine[k], err_msg=k)


class ProprioReader(Zero):
    """Chunks that hash the proprio reading: any change in what the robot senses changes the actions."""

    name = "proprio-reader"

    def spec(self):
        from harness.interfaces.backbone import BackboneSpec

        return BackboneSpec(chunk_size=8, cameras=(), proprio=True)

    def act(self, obs):
        phase = float(np.frombuffer(np.asarray(obs.proprio, dtype=np.float64).tobytes(), dtype=np.uint8).sum())
        chunk = np.zeros((8, 7))
        chunk[:, 0] = 0.3 * np.sin(phase + np.arange(8))
        chunk[:, 6] = -1.0
        return chunk


def test_scene_stressors_leave_a_camera_less_backbone_alone(env, spatial_suite):
    """Camera pose and light change only what cameras see: the episode of a proprio-only backbone is bit-identical
    (the env's refresh after a sim stressor must not shift robosuite's sensor sampling either)."""

    def episode(stressors):
        backbone = ProprioReader(NoParams())
        out = run_episode(env, BackboneLayer(backbone), context(spatial_suite, 6, max_steps=24),
                          spatial_suite.init_states(0)[6], "task", backbone.spec(), sim_stressors=stressors)
        assert out.error is None, out.error
        return out

    clean = episode([])
    scene = episode([make(CameraShift, spatial_suite, 5, init=6), make(LightChange, spatial_suite, 5, init=6)])
    assert all(r["events"] for r in scene.stress)
    assert scene.actions_digest == clean.actions_digest
    moved = episode([make(JointOffset, spatial_suite, 3, init=6)])
    assert moved.actions_digest != clean.actions_digest
