"""How far robosuite's plain soft reset (`hard_reset=False`) drifts from the official hard reset.

Same generator state, same random actions, a whole episode each way on LIBERO's env itself (cameras off: they do not
change the physics). Prints the first step whose full sim state differs and the end-effector deviation.

    python benchmarks/soft_reset_drift.py libero_spatial
"""

from __future__ import annotations

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("RCRM_HARNESS_PLUGINS", "libero_suites,builtin_backbones,builtin_stressors,builtin_guards")


def episode(env, raw, init_state, steps: int, soft: bool) -> tuple[np.ndarray, np.ndarray]:
    from harness.interfaces.backbone import DUMMY_ACTION

    raw.env.hard_reset = not soft
    np.random.seed(0)
    raw.reset()
    raw.set_init_state(init_state)
    rng = np.random.default_rng(0)
    eef, states = [], []
    for _ in range(10):
        raw.step(DUMMY_ACTION.tolist())
    for _ in range(steps):
        action = rng.uniform(-1, 1, 7)
        action[6] = np.sign(action[6])
        obs, _, _, _ = raw.step(action.tolist())
        eef.append(obs["robot0_eef_pos"])
        states.append(env.state())
    return np.array(eef), np.array(states)


def main(suite_name: str) -> None:
    from harness.infra.gl import ensure_gl
    from harness.interfaces.registry import build_registry

    ensure_gl()
    suite = build_registry().get("suite", suite_name).cls()
    init_state = suite.init_states(0)[0]
    env = suite.make_env(0)
    raw = env.raw_env()
    for cam in ("agentview", "robot0_eye_in_hand"):
        raw.env.modify_observable(f"{cam}_image", "enabled", False)
    episode(env, raw, init_state, suite.max_steps, soft=False)  # the soft reset then starts from a used env
    hard_eef, hard_states = episode(env, raw, init_state, suite.max_steps, soft=False)
    soft_eef, soft_states = episode(env, raw, init_state, suite.max_steps, soft=True)
    differ = np.flatnonzero(np.any(hard_states != soft_states, axis=1))
    first = int(differ[0]) if differ.size else None
    print(f"{suite_name}: first differing policy step {first}; end-effector deviation max "
          f"{1000 * np.abs(hard_eef - soft_eef).max():.3f} mm, final "
          f"{1000 * np.linalg.norm(hard_eef[-1] - soft_eef[-1]):.3f} mm")
    env.close()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "libero_spatial")
