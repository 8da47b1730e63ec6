"""The loop follows the official OpenVLA-OFT LIBERO protocol, checked against the real simulator."""

from __future__ import annotations

import numpy as np
import pytest

from harness.interfaces.backbone import DUMMY_ACTION, Backbone, BackboneSpec, EpisodeContext, Observation
from harness.pipeline.episode import WAIT_STEPS, run_episode
from harness.interfaces.policy import BackboneLayer
from harness.interfaces.registry import build_registry


class CountingEnv:
    """A real LIBERO env with every call counted (a recorder around the real thing, not a mock)."""

    def __init__(self, env) -> None:
        self.env = env
        self.steps: list[tuple[np.ndarray, tuple[str, ...]]] = []
        self.constructions = env.constructions

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action, frames=()):
        self.steps.append((np.array(action), tuple(frames)))
        return self.env.step(action, frames)


class ChunkRecorder(Backbone):
    name = "chunk-recorder"
    version = "1.0"

    def __init__(self, params=None, chunk: int = 4, cameras: tuple[str, ...] = ()) -> None:
        super().__init__(params)
        self.chunk = chunk
        self.cameras = cameras
        self.seen_steps: list[int] = []
        self.images: list[dict[str, np.ndarray]] = []

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=self.chunk, cameras=self.cameras)

    def act(self, obs: Observation) -> np.ndarray:
        self.seen_steps.append(obs.step)
        self.images.append(obs.images)
        chunk = np.tile(DUMMY_ACTION, (self.chunk, 1))
        chunk[:, 0] = 0.2  # move, so steps are distinguishable from the wait action
        return chunk


@pytest.fixture(scope="module")
def spatial_env(spatial_suite):
    env = spatial_suite.make_env(0)
    yield env
    env.close()


def _context(suite, max_steps: int, init: int = 0) -> EpisodeContext:
    return EpisodeContext(suite=suite.name, task_id=0, task_name=suite.task(0).name, init_index=init, seed=0,
                          arm="unguarded", max_steps=max_steps)


def test_official_max_steps_per_suite():
    registry = build_registry()
    budgets = {name: registry.get("suite", name).cls.max_steps for name in ("spatial", "object", "goal", "10", "long", "90")}
    assert budgets == {"spatial": 220, "object": 280, "goal": 300, "10": 520, "long": 520, "90": 400}
    assert registry.get("suite", "spatial").cls.init_states_per_task == 50


def test_init_state_is_really_applied(spatial_suite, spatial_env):
    states = spatial_suite.init_states(0)
    assert states.shape[0] == 50
    for i in (0, 7, 49):
        spatial_env.reset(states[i], i)
        np.testing.assert_array_equal(spatial_env.state(), states[i])
    # and different init states are different worlds
    assert not np.array_equal(states[0], states[7])


def test_wait_steps_then_queries_when_queue_empty(spatial_suite, spatial_env):
    env = CountingEnv(spatial_env)
    backbone = ChunkRecorder(chunk=4)
    max_steps = 18
    outcome = run_episode(
        env, BackboneLayer(backbone), _context(spatial_suite, max_steps), spatial_suite.init_states(0)[0],
        "instruction", backbone.spec(),
    )
    assert outcome.error is None
    actions = np.array([a for a, _ in env.steps])
    # exactly 10 dummy wait steps come first, then only policy actions
    assert WAIT_STEPS == 10
    np.testing.assert_array_equal(actions[:WAIT_STEPS], np.tile(DUMMY_ACTION, (WAIT_STEPS, 1)))
    assert np.all(actions[WAIT_STEPS:, 0] == 0.2)
    assert len(actions) == WAIT_STEPS + max_steps
    assert outcome.steps == max_steps and not outcome.success
    # queried at steps 0, 4, 8, ... (queue refilled only when empty); the last chunk is cut at max steps
    assert backbone.seen_steps == [0, 4, 8, 12, 16]
    assert outcome.queries == 5
    np.testing.assert_array_equal(outcome.executed, actions[WAIT_STEPS:])


def test_backbone_images_are_rotated_180_degrees(spatial_suite, spatial_env):
    backbone = ChunkRecorder(chunk=8, cameras=("agentview", "robot0_eye_in_hand"))
    outcome = run_episode(
        spatial_env, BackboneLayer(backbone), _context(spatial_suite, 1), spatial_suite.init_states(0)[0],
        "instruction", backbone.spec(), render="every-step",
    )
    assert outcome.error is None
    first = backbone.images[0]
    assert set(first) == {"agentview", "robot0_eye_in_hand"}
    assert first["agentview"].shape == (256, 256, 3) and first["agentview"].dtype == np.uint8
    # After the episode the env's latest frame is a step later; re-run to compare the same frame: the image the
    # backbone got at step 0 is robosuite's raw frame of the 10th wait step, flipped on both axes.
    spatial_env.prepare(("agentview",), True)
    spatial_env.reset(spatial_suite.init_states(0)[0], 0)
    for _ in range(WAIT_STEPS):
        spatial_env.step(DUMMY_ACTION, ("agentview",))
    raw = spatial_env._obs["agentview_image"]
    np.testing.assert_array_equal(first["agentview"], raw[::-1, ::-1])
    assert not np.array_equal(raw, raw[::-1, ::-1])


def test_proprio_is_eef_pos_axis_angle_gripper(spatial_suite, spatial_env):
    from harness.infra.proprio import quat_xyzw_to_axis_angle

    spatial_env.prepare((), False)
    spatial_env.reset(spatial_suite.init_states(0)[3])
    obs = spatial_env.observation(0, (), False)
    assert obs.proprio.shape == (8,)
    np.testing.assert_allclose(obs.proprio[:3], obs.robot["robot0_eef_pos"])
    np.testing.assert_allclose(obs.proprio[6:], obs.robot["robot0_gripper_qpos"])
    # axis-angle of a known quaternion: 90 degrees about z
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    np.testing.assert_allclose(quat_xyzw_to_axis_angle(q), [0, 0, np.pi / 2], atol=1e-12)
    # no antipodal flip (the convention checkpoints were trained with): w < 0 gives an angle above pi
    np.testing.assert_allclose(np.linalg.norm(quat_xyzw_to_axis_angle(-q)), 2 * np.pi - np.pi / 2, atol=1e-12)
    assert obs.privileged is None


def test_fixture_layout_is_the_official_one_for_each_episode(spatial_suite):
    """LIBERO places fixtures (here a cabinet and a stove) from NumPy's global stream at each hard reset; episode i
    must get the layout of the official loop (seed(0) at construction, then i resets), whatever ran before."""
    import mujoco

    def fixture_poses(env) -> np.ndarray:
        model = env.sim_handle().model
        ids = [i for i in range(model.nbody) if model.body_jntnum[i] == 0 and "_main" in (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or "")]
        assert ids, "task 0 of LIBERO-Spatial has fixtures"
        return np.concatenate([model.body_pos[ids].ravel(), model.body_quat[ids].ravel()])

    states = spatial_suite.init_states(0)
    official = spatial_suite.make_env(0)
    try:
        # the official sequence: episodes 0, 1, 2 in order on a freshly seeded env
        layouts = []
        for i in range(3):
            official._env.reset()
            official._env.set_init_state(states[i])
            layouts.append(fixture_poses(official))
        assert not np.array_equal(layouts[1], layouts[2])
        # ours: out of order, repeated, on the same env
        for i in (2, 0, 2, 1):
            official.reset(states[i], i)
            np.testing.assert_array_equal(fixture_poses(official), layouts[i])
    finally:
        official.close()
