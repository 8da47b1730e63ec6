"""The `scripted` backbone on the real LIBERO simulator: it solves real tasks, `zero` does not, its chunks are
deterministic and in bounds, and a goal it cannot handle becomes an error record naming the predicate."""

from __future__ import annotations

import numpy as np
import pytest

from harness.interfaces.backbone import DUMMY_ACTION, Observation, PrivilegedView
from harness.pipeline.config import RunConfig
from harness.pipeline.episode import WAIT_STEPS
from harness.results.records import read_records
from harness.pipeline.plan import EpisodeSpec
from harness.pipeline.worker import EpisodeRunner
from harness.plugins.scripted import Scripted
from tests.conftest import run_cli

# One fixed episode per suite. Any task/init the expert solves would do; these are quick ones (~100-120 steps).
SPATIAL_TASK, SPATIAL_INIT = 2, 1
OBJECT_TASK, OBJECT_INIT = 3, 0


def _cli_records(tmp_path, suite: str, backbone: str, task: int, init: int):
    out = tmp_path / f"{suite}-{backbone}"
    proc = run_cli(
        "--suite", suite, "--backbone", backbone, "--tasks", str(task), "--init", str(init), "--guard", "off",
        "--workers", "0", "--no-progress", "--out", str(out),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    records = read_records(out / "records.jsonl")
    assert len(records) == 1
    return records[0]


@pytest.mark.parametrize(
    "suite, task, init, max_steps",
    [("spatial", SPATIAL_TASK, SPATIAL_INIT, 220), ("object", OBJECT_TASK, OBJECT_INIT, 280)],
)
def test_scripted_solves_a_real_task_through_the_cli(tmp_path, suite, task, init, max_steps):
    rec = _cli_records(tmp_path, suite, "scripted", task, init)
    assert rec.error is None
    assert rec.success is True
    assert rec.max_steps == max_steps
    assert 0 < rec.steps < max_steps
    assert rec.privileged is True
    assert rec.backbone == "scripted"
    assert rec.policy_queries == -(-rec.steps // 8)  # 8-action chunks, the last one cut short by success


def test_scripted_solves_a_task_at_one_action_a_query(tmp_path):
    """The skills' phase timers measure steps, not queries: a grasp still closes for 16 steps when the expert
    re-plans at every step. With timers that counted queries, `chunk_size=1` shortened every phase eightfold and
    the expert failed task 0 on each of its first 4 fresh placements; now it solves them."""
    out = tmp_path / "chunk1"
    proc = run_cli(
        "--suite", "spatial", "--tasks", "0", "--init", "fresh:2", "--backbone-opt", "chunk_size=1", "--guard", "off",
        "--workers", "0", "--no-progress", "--out", str(out),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    records = read_records(out / "records.jsonl")
    assert len(records) == 2
    for rec in records:
        assert rec.error is None and rec.success is True
        assert rec.policy_queries == rec.steps  # one action a query: re-planned at every step


def test_zero_fails_with_exactly_max_steps(tmp_path):
    rec = _cli_records(tmp_path, "spatial", "zero", SPATIAL_TASK, SPATIAL_INIT)
    assert rec.error is None
    assert rec.success is False
    assert rec.steps == 220
    assert rec.policy_queries == 220
    assert rec.privileged is False


@pytest.fixture(scope="module")
def runner():
    config = RunConfig(suite="spatial", tasks=(SPATIAL_TASK,), inits=(SPATIAL_INIT,), backbone="scripted")
    r = EpisodeRunner(config, run_id="test-scripted", run_dir=None)
    yield r
    r.close()


def _rollout(env, init_state, init_index: int, backbone: Scripted, queries: int) -> list[np.ndarray]:
    """Run `queries` chunks of a fresh episode (the official reset for `init_index`) and return them."""
    env.prepare((), False)
    env.reset(init_state, init_index)
    backbone.reset("")
    for _ in range(WAIT_STEPS):
        env.step(DUMMY_ACTION)
    chunks, steps = [], 0
    for _ in range(queries):
        chunk = backbone.act(env.observation(steps, (), True))
        chunks.append(np.array(chunk))
        for a in chunk:
            if env.step(a):
                return chunks
            steps += 1
    return chunks


def test_chunks_are_deterministic_finite_and_in_bounds(runner):
    env = runner.env_for(SPATIAL_TASK)
    init_state = runner.suite.init_states(SPATIAL_TASK)[SPATIAL_INIT]
    # Far enough to cover approach, descent, closing and lifting (the grasp is at ~step 40).
    first = _rollout(env, init_state, SPATIAL_INIT, Scripted(), queries=9)
    second = _rollout(env, init_state, SPATIAL_INIT, Scripted(), queries=9)
    assert len(first) == len(second) == 9
    for a, b in zip(first, second):
        assert a.shape == (8, 7)
        assert np.array_equal(a, b)
        assert np.all(np.isfinite(a))
        assert np.all(np.abs(a) <= 1.0)
    # Both gripper commands occur: it opened to approach and closed on the bowl.
    grip = np.concatenate([c[:, 6] for c in first])
    assert {-1.0, 1.0} <= set(grip.tolist())
    # Same state, same memory: two fresh backbones asked about one observation agree.
    env.reset(init_state, SPATIAL_INIT)
    obs = env.observation(0, (), True)
    a, b = Scripted(), Scripted()
    a.reset("")
    b.reset("")
    assert np.array_equal(a.act(obs), b.act(obs))


def test_unsupported_predicate_raises_naming_it():
    obs = Observation(
        images={},
        proprio=np.zeros(8),
        robot={},
        step=0,
        privileged=PrivilegedView(raw_obs={}, goal_state=[["frobnicate", "akita_black_bowl_1"]], env=None),
    )
    backbone = Scripted()
    backbone.reset("")
    with pytest.raises(NotImplementedError, match="scripted: predicate 'frobnicate' not supported"):
        backbone.act(obs)


def test_unsupported_predicate_becomes_an_error_record(runner):
    env = runner.env_for(SPATIAL_TASK)
    real_goal = env.goal_state
    env.goal_state = [["frobnicate", "akita_black_bowl_1"]]
    try:
        rec = runner.run(EpisodeSpec(index=0, task_id=SPATIAL_TASK, init_index=SPATIAL_INIT, arm="unguarded", stress_id="none"))
    finally:
        env.goal_state = real_goal
    assert rec.success is False
    assert rec.error is not None
    assert rec.error["type"] == "NotImplementedError"
    assert "frobnicate" in rec.error["message"]
    assert rec.steps == 0
