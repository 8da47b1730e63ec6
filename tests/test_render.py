"""On-demand rendering gives backbones and stressors bit-identical frames to the official every-step rendering."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harness.pipeline.config import RunConfig, StressCondition
from harness.pipeline.plan import EpisodeSpec
from harness.pipeline.worker import EpisodeRunner
from harness.suites.lazy_cameras import predict_samples
from tests import throughput_plugins as tp

PLUGINS = ("tests.throughput_plugins",)
PROBE = StressCondition((("digest-probe", 3, ()),))


def test_predicted_samples_match_robosuite_observable():
    """The timer replay agrees with robosuite's own Observable over forced updates and thousands of substeps."""
    from robosuite.utils.observables import Observable, sensor

    taken: list[int] = []

    @sensor(modality="image")
    def probe(obs_cache):
        taken.append(clock[0])
        return np.zeros(3)

    clock = [0]
    obs = Observable("probe", probe, sampling_rate=20)
    rng = np.random.default_rng(0)
    dt = 0.002
    for step in range(600):
        if rng.random() < 0.05:  # a reset or a refresh: forced samples in between steps
            obs.update(dt, {}, force=True)
        predicted = predict_samples(obs, 50, dt)
        start = len(taken)
        for sub in range(50):
            clock[0] = sub
            obs.update(dt, {})
        assert taken[start:] == predicted, f"step {step}"
        if rng.random() < 0.02:
            obs.reset()


@pytest.fixture(scope="module")
def runner():
    config = RunConfig(suite="libero_spatial", tasks=(0,), inits=(0,), backbone="digest-cam", plugins=PLUGINS,
                       conditions=(StressCondition(), PROBE))
    r = EpisodeRunner(config, "render-test", None)
    yield r
    r.close()


def _run(runner: EpisodeRunner, render: str, reset: str, condition: StressCondition, max_steps: int | None):
    runner.config = dataclasses.replace(runner.config, render=render, max_steps=max_steps)
    runner.max_steps = max_steps if max_steps is not None else runner.suite.max_steps
    env = runner.env_for(0)
    env.reset_mode = reset
    tp.RECEIVED.clear()
    renders = env.renders
    record = runner.run(EpisodeSpec(0, 0, 0, "unguarded", condition.stress_id))
    return record, list(tp.RECEIVED), env.renders - renders


def test_on_demand_inputs_match_every_step_over_a_full_episode(runner):
    """A chunk-8 camera backbone and a stressor that reads the other camera, one full 220-step episode each way:
    every frame either receives is bit-identical, and so is every action executed."""
    official, official_seen, _ = _run(runner, "every-step", "hard", PROBE, None)
    fast, fast_seen, renders = _run(runner, "on-demand", "fast", PROBE, None)
    assert official.error is None and fast.error is None, (official.error, fast.error)
    assert official.steps == fast.steps == runner.suite.max_steps
    assert official.policy_queries == fast.policy_queries == -(-runner.suite.max_steps // 8)
    # At every query the stressor and then the backbone each saw both cameras.
    assert len(official_seen) == 4 * official.policy_queries
    assert {cam for _, _, cam, _ in official_seen} == {"agentview", "robot0_eye_in_hand"}
    assert fast_seen == official_seen
    assert fast.actions_digest == official.actions_digest
    # Both cameras at each query, and nothing else: the wait steps and the 7 steps in 8 in between cost no render.
    assert renders == 2 * fast.policy_queries


def test_an_unread_camera_is_never_rendered(runner):
    record, seen, renders = _run(runner, "on-demand", "fast", StressCondition(), 24)
    assert record.error is None
    assert {cam for _, _, cam, _ in seen} == {"agentview"}
    assert renders == record.policy_queries == 3
    env = runner.env_for(0)
    assert env.frame("robot0_eye_in_hand") is None
    with pytest.raises(RuntimeError, match="not rendered"):
        env.observation(24, ("robot0_eye_in_hand",), False)
