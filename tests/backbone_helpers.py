"""Shared by the learned-backbone tests (`test_backbone_lerobot.py`, `test_backbone_oft.py`)."""

from __future__ import annotations

from harness.interfaces.backbone import DUMMY_ACTION, Observation

CAMERAS = ("agentview", "robot0_eye_in_hand")


def libero_observation(suite, cameras: tuple[str, ...] = CAMERAS) -> Observation:
    """A real observation of the suite's task 0, init state 0, after the official wait steps, both cameras."""
    env = suite.make_env(0)
    try:
        env.prepare(cameras, False)
        env.reset(suite.init_states(0)[0], 0)
        for i in range(10):
            env.step(DUMMY_ACTION, cameras if i == 9 else ())
        return env.observation(0, cameras, False)
    finally:
        env.close()
