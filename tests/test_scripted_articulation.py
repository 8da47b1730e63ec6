"""The scripted expert's articulation skills and goal ordering on the real LIBERO simulator: it opens a drawer,
turns a stove knob, does a two-stage task (bowl into an open drawer, then the drawer shut, though the goal lists the
`close` first), reads the fixtures' own articulation ranges, and the goals it cannot do (open a hinged door, put a
mug in the microwave) become error records naming the predicate. Horizons are cut to a little over what each episode needs (measured: 174, 109 and 258 steps)."""

from __future__ import annotations

import pytest

from harness.pipeline.config import RunConfig
from harness.pipeline.plan import EpisodeSpec
from harness.pipeline.worker import EpisodeRunner
from harness.plugins.scripted import articulation as art
from harness.plugins.scripted.goals import Subgoal
from harness.plugins.scripted.order import current_goal
from harness.plugins.scripted.scene import Scene

GOAL_OPEN_DRAWER, GOAL_TURN_ON_STOVE = 0, 7  # LIBERO-Goal task ids
LONG_DRAWER_AND_CLOSE, LONG_MUG_IN_MICROWAVE = 3, 9  # LIBERO-10 task ids
LIBERO_90_OPEN_MICROWAVE = 35


def _runner(suite: str, tasks: tuple[int, ...], max_steps: int) -> EpisodeRunner:
    config = RunConfig(suite=suite, tasks=tasks, inits=(0,), backbone="scripted", max_steps=max_steps)
    return EpisodeRunner(config, run_id=f"test-articulation-{suite}", run_dir=None)


def _episode(runner: EpisodeRunner, task: int):
    return runner.run(EpisodeSpec(index=0, task_id=task, init_index=0, arm="unguarded", stress_id="none"))


def _scene(runner: EpisodeRunner, task: int) -> Scene:
    env = runner.env_for(task)
    env.prepare((), False)
    env.reset(runner.suite.init_states(task)[0], 0)
    inner = env.observation(0, (), True).privileged.env
    return Scene(inner.env if hasattr(inner, "env") else inner)


@pytest.fixture(scope="module")
def goal_runner():
    r = _runner("goal", (GOAL_OPEN_DRAWER, GOAL_TURN_ON_STOVE), max_steps=200)
    yield r
    r.close()


@pytest.mark.parametrize("task", [GOAL_OPEN_DRAWER, GOAL_TURN_ON_STOVE])
def test_opens_a_drawer_and_turns_a_knob(goal_runner, task):
    rec = _episode(goal_runner, task)
    assert rec.error is None
    assert rec.success is True
    assert rec.privileged is True
    assert 0 < rec.steps < 200


def test_reads_the_fixtures_own_ranges_and_fails_where_the_state_says_no(goal_runner):
    scene = _scene(goal_runner, GOAL_OPEN_DRAWER)
    drawer = art.joint(scene, "wooden_cabinet_1_middle_region")
    assert drawer.kind == art.SLIDE
    assert art.goal_qpos(scene, drawer, "open") == (pytest.approx(-0.15), -1.0)  # open range [-0.16, -0.14]
    assert art.goal_qpos(scene, drawer, "close")[1] == 1.0
    # A table region has no joint to articulate, and says so.
    with pytest.raises(ValueError, match="no slide or hinge joint"):
        art.joint(scene, "main_table_plate_region")
    # The drawer starts shut: `in` it asks for it to be opened first. (Shut is qpos 0.0, which LIBERO's `close`
    # does not count as closed: it wants qpos > 0, so the drawer skill pushes it home against its stop.)
    into = Subgoal("in", "akita_black_bowl_1", "wooden_cabinet_1_middle_region")
    assert current_goal(scene, [into]) == Subgoal("open", "wooden_cabinet_1_middle_region")


@pytest.fixture(scope="module")
def long_runner():
    r = _runner("10", (LONG_DRAWER_AND_CLOSE, LONG_MUG_IN_MICROWAVE), max_steps=300)
    yield r
    r.close()


def test_two_stage_task_puts_in_before_closing(long_runner):
    # Goal: (close white_cabinet_1_bottom_region) (in akita_black_bowl_1 white_cabinet_1_bottom_region).
    scene = _scene(long_runner, LONG_DRAWER_AND_CLOSE)
    goals = [Subgoal("close", "white_cabinet_1_bottom_region"),
             Subgoal("in", "akita_black_bowl_1", "white_cabinet_1_bottom_region")]
    assert current_goal(scene, goals) == goals[1]  # the drawer starts open: the bowl goes in first
    rec = _episode(long_runner, LONG_DRAWER_AND_CLOSE)
    assert rec.error is None
    assert rec.success is True
    assert 0 < rec.steps < 300


def test_opening_a_hinged_door_is_an_error_record_naming_the_predicate():
    # LIBERO-90's "open the microwave": the one predicate-object pair of the three suites the expert cannot do.
    runner = _runner("90", (LIBERO_90_OPEN_MICROWAVE,), max_steps=50)
    try:
        rec = _episode(runner, LIBERO_90_OPEN_MICROWAVE)
    finally:
        runner.close()
    assert rec.success is False
    assert rec.error is not None
    assert rec.error["type"] == "NotImplementedError"
    assert "'open'" in rec.error["message"] and "microwave_1" in rec.error["message"]
    assert rec.steps == 0


def test_putting_a_mug_in_the_microwave_is_an_error_record_naming_the_predicate(long_runner):
    rec = _episode(long_runner, LONG_MUG_IN_MICROWAVE)
    assert rec.success is False
    assert rec.error is not None
    assert rec.error["type"] == "NotImplementedError"
    assert "'in'" in rec.error["message"] and "microwave_1_heating_region" in rec.error["message"]
    assert rec.steps == 0
