"""The scripted expert's rim grasp of a flat object on the real LIBERO simulator: LIBERO-Goal's plate ("push the
plate to the front of the stove") is pinched at its rim from a height the fingers can reach above the table, and the
episode succeeds. Before the floor clamp the grasp sat 1.4 cm too low, every descent stalled on the table and the
expert gave up (0/10 on this task). Init state 2 needs 152 steps (measured); the horizon is cut to 180."""

from __future__ import annotations

import pytest

from harness.pipeline.config import RunConfig
from harness.pipeline.worker import EpisodeRunner, EpisodeSpec
from harness.plugins.scripted.grasp import MIN_ABOVE_SUPPORT, plan_grasp
from harness.plugins.scripted.scene import Scene

GOAL_PUSH_PLATE, INIT = 5, 2
MAX_STEPS = 180


@pytest.fixture(scope="module")
def runner():
    config = RunConfig(suite="goal", tasks=(GOAL_PUSH_PLATE,), inits=(INIT,), backbone="scripted", max_steps=MAX_STEPS)
    r = EpisodeRunner(config, run_id="test-scripted-grasp", run_dir=None)
    yield r
    r.close()


def test_a_plate_is_pinched_above_the_table(runner):
    env = runner.env_for(GOAL_PUSH_PLATE)
    env.prepare((), False)
    env.reset(runner.suite.init_states(GOAL_PUSH_PLATE)[INIT], 0)
    inner = env.observation(0, (), True).privileged.env
    scene = Scene(inner.env if hasattr(inner, "env") else inner)
    grasp = plan_grasp(scene, "plate_1")
    bottom = float(scene.box("plate_1").lo[2])
    assert grasp.kind == "rim"  # wider than the open fingers
    assert grasp.pos[2] >= bottom + MIN_ABOVE_SUPPORT - 1e-9


def test_the_plate_reaches_the_front_of_the_stove(runner):
    rec = runner.run(EpisodeSpec(index=0, task_id=GOAL_PUSH_PLATE, init_index=INIT, arm="unguarded", stress_id="none"))
    assert rec.error is None
    assert rec.success is True
    assert 0 < rec.steps < MAX_STEPS
