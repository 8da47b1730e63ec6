"""The cheap reset is bit-identical to robosuite's hard reset, and no model edit outlives its episode."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from harness.interfaces.backbone import DUMMY_ACTION, EpisodeContext
from harness.interfaces.registry import build_registry
from harness.suites.libero_reset import OfficialRngCursor
from harness.suites.model_snapshot import ModelSnapshot
from tests.throughput_plugins import ModelPoke, PokeParams

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")
# Arena scratch that MuJoCo fills only for sparse Jacobians or island discovery, both off in LIBERO's scenes: it
# holds whatever the arena held before, which differs between a fresh MjData and a reused one.
SCRATCH = {f"{m}_{f}" for m in ("efc_J", "efc_JT", "efc_AR") for f in ("colind", "rowadr", "rownnz", "rowsuper")}
SCRATCH |= {"efc_island", "dof_island", "dof_islandind", "island_dofind", "island_efcind"}


def _data_arrays(env) -> dict[str, np.ndarray]:
    d = env.raw_env().env.sim.data._data
    assert d.nisland == 0  # else the island fields are real data and must be compared
    out = {}
    for name in dir(d):
        value = getattr(d, name, None) if not name.startswith("_") else None
        if isinstance(value, np.ndarray) and name not in SCRATCH:
            out[name] = np.array(value)
    return out


def _look(env) -> str:
    """A render of the current state (post-step; the same call in both loops)."""
    sim = env.raw_env().env.sim
    return hashlib.md5(sim.render(camera_name="agentview", width=256, height=256).tobytes()).hexdigest()


def _drive(env, step, steps: int, seed: int) -> dict:
    """10 wait steps and `steps` random actions through `step(action)`; renders at three points."""
    rng = np.random.default_rng(seed)
    looks = {0, steps // 2, steps - 1}
    frames, states = [], [env.state()]
    for _ in range(10):
        step(DUMMY_ACTION)
    for k in range(steps):
        action = rng.uniform(-1, 1, 7)
        action[6] = np.sign(action[6])
        step(action)
        states.append(env.state())
        if k in looks:
            frames.append(_look(env))
    model = ModelSnapshot.take(env.raw_env().env.sim.model._model)
    return {"states": np.array(states), "frames": frames, "data": _data_arrays(env), "model": model.small,
            "structs": model.struct_values}


def _episode(env, init_state, index: int, steps: int) -> dict:
    """Our env: `reset(init_state, index)`, then the steps (no camera frames asked for)."""
    env.reset(init_state, index)
    return _drive(env, lambda a: env.step(a, frames=()), steps, index)


def _official_episode(env, init_state, index: int, steps: int) -> dict:
    """OpenVLA-OFT's calls on LIBERO's env itself: `env.reset()`, `set_init_state`, `env.step` (cameras off: they
    do not change the physics, and the renders compared are taken the same way in both loops)."""
    raw = env.raw_env()
    raw.reset()
    raw.set_init_state(init_state)
    return _drive(env, lambda a: raw.step(np.asarray(a, dtype=np.float64).tolist()), steps, index)


def _assert_same(a: dict, b: dict, what: str) -> None:
    assert a["frames"] == b["frames"], what
    diff = np.flatnonzero(np.any(a["states"] != b["states"], axis=1))
    assert diff.size == 0, f"{what}: sim states differ from step {diff[:1]}"
    bad = [k for k in a["data"] if not np.array_equal(a["data"][k], b["data"][k], equal_nan=True)]
    assert not bad, f"{what}: MjData fields differ: {bad}"
    bad = [k for k in a["model"] if not np.array_equal(a["model"][k], b["model"][k], equal_nan=True)]
    assert not bad, f"{what}: model fields differ: {bad}"
    bad = [k for k, v in a["structs"].items() if not np.array_equal(v, b["structs"][k])]
    assert not bad, f"{what}: model options differ: {bad}"


def _scene(env) -> tuple[np.ndarray, np.ndarray]:
    model = env.raw_env().env.sim.model._model
    return env.state(), np.concatenate([model.body_pos.ravel(), model.body_quat.ravel()])


@pytest.mark.parametrize("suite_name", SUITES)
def test_fast_reset_is_bit_identical_to_the_official_loop(suite_name):
    """The official loop on a fresh env (seed 0; episode 0; reset for episode 1) against ours in a fresh worker that
    starts at init state 1 (it must replay reset 0 to get the official generator state) and then runs init state 0:
    the scene of episode 1 (fixture placement drawn from NumPy's global generator) and every step's full sim
    state, the renders, the final MjData and the final model of episode 0 agree bit for bit."""
    suite = build_registry().get("suite", suite_name).cls()
    inits = suite.init_states(0)
    env = suite.make_env(0)
    raw = env.raw_env().env
    try:
        for cam in ("agentview", "robot0_eye_in_hand"):
            raw.modify_observable(f"{cam}_image", "enabled", False)
        np.random.seed(0)  # what env.seed(0) did right after construction
        official = _official_episode(env, inits[0], 0, suite.max_steps)
        env.raw_env().reset()
        env.raw_env().set_init_state(inits[1])
        official_1 = _scene(env)

        for cam in ("agentview", "robot0_eye_in_hand"):
            raw.modify_observable(f"{cam}_image", "enabled", True)
        env.reset_mode = "fast"
        env._rng = OfficialRngCursor(0)  # as in a fresh worker
        env.reset(inits[1], 1)
        assert env._rng.replays == 1
        ours_1 = _scene(env)
        assert np.array_equal(ours_1[1], official_1[1]), "episode 1 scene (fixture placement) differs"
        assert np.array_equal(ours_1[0], official_1[0])
        ours = _episode(env, inits[0], 0, suite.max_steps)
        assert env.hard_resets == 0 and env.fast_resets == 3, env.last_fallback
        _assert_same(official, ours, suite_name)
    finally:
        env.close()


def test_model_edits_do_not_leak_into_the_next_episode(spatial_suite):
    """A sim stressor that edits the model behind the harness's back (no `set_model`, no restore) changes its own
    episode and none after it; an edit of a texture (which lives in the GL context too) forces a hard reset."""
    inits = spatial_suite.init_states(0)
    env = spatial_suite.make_env(0)
    try:
        env.prepare(("agentview",), False)
        clean = _episode(env, inits[0], 0, 40)

        def frame_now() -> str:
            env.refresh(("agentview",))
            return hashlib.md5(env.frame("agentview").tobytes()).hexdigest()

        env.reset(inits[0], 0)
        plain = frame_now()
        env.reset(inits[0], 0)
        poke = ModelPoke(PokeParams(scale=1.0), severity=5)
        poke.begin_episode(EpisodeContext("libero_spatial", 0, "t", 0, 0, "unguarded", 40))
        poke.apply(env.sim_handle(), poke.rng("sim"))
        assert frame_now() != plain  # the edits are visible in their own episode
        for _ in range(20):
            env.step(DUMMY_ACTION, frames=())
        after = _episode(env, inits[0], 0, 40)
        _assert_same(clean, after, "after a model-poke episode")
        assert env.hard_resets == 0, env.last_fallback
        env.reset(inits[0], 0)
        assert frame_now() == plain

        handle = env.sim_handle()
        handle.model.tex_data[:1000] ^= 0xFF
        again = _episode(env, inits[0], 0, 40)
        assert env.hard_resets == 1 and "large model fields" in env.last_fallback
        _assert_same(clean, again, "after a texture edit")
    finally:
        env.close()
