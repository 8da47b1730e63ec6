"""The scheduler's assignment rule (`harness.pipeline.executors.scheduler.WorkQueue`): as few env constructions as the balance
allows, and no worker left with a tail another one could share. Pure logic; the executors themselves are driven by
test_robustness.py (crashes, timeouts), test_ray.py and test_throughput.py."""

from __future__ import annotations

from collections import Counter

from harness.pipeline.config import RunConfig
from harness.pipeline.executors.scheduler import WorkQueue
from harness.pipeline.plan import pair_groups, plan


def config(tasks=(0, 1), inits=range(8), guard=None) -> RunConfig:
    return RunConfig(suite="libero_spatial", tasks=tuple(tasks), inits=tuple(inits), guard=guard)


def test_pair_groups_keep_the_arms_of_a_pair_together_by_task():
    groups = pair_groups(plan(config(inits=range(3), guard="identity")))
    assert list(groups) == [0, 1]
    assert [[(s.init_index, s.arm) for s in g] for g in groups[0]] == [
        [(0, "unguarded"), (0, "guarded")], [(1, "unguarded"), (1, "guarded")], [(2, "unguarded"), (2, "guarded")]]


def test_two_workers_on_two_tasks_each_take_one_task_whole():
    queue = WorkQueue(plan(config()))
    working: Counter = Counter()
    first = queue.take(None, working, None, None)
    working[first[0].task_id] += 1
    second = queue.take(None, working, None, None)
    assert (first[0].task_id, second[0].task_id) == (0, 1)
    working[second[0].task_id] += 1
    # Each then stays on its own task to the end: two env constructions in all.
    for task in (0, 1):
        taken = [queue.take(task, working, 2.5, 5.0) for _ in range(7)]
        assert {s.task_id for g in taken for s in g} == {task}
        assert [g[0].init_index for g in taken] == list(range(1, 8))
    assert not queue


def test_a_worker_whose_task_ran_out_joins_only_where_that_is_worth_an_env():
    queue = WorkQueue(plan(config(tasks=(0, 1), inits=range(8))))
    queue.groups[0].clear()  # worker A has finished task 0; worker B is on task 1 with 8 episodes left
    working = Counter({1: 1})
    # 8 episodes x 2.5 s left against a 5 s env build: A joins, from the back of the task.
    joined = queue.take(0, working, 2.5, 5.0)
    assert joined is not None and joined[0].task_id == 1 and joined[0].init_index == 7
    # One episode left, a 5 s env build: B finishes it sooner than A could build its env. A waits (says no).
    while len(queue.groups[1]) > 1:
        queue.groups[1].popleft()
    assert queue.take(0, working, 2.5, 5.0) is None
    # The same last episode on a slow backbone (30 s an episode): worth the build.
    assert queue.take(0, working, 30.0, 5.0) is not None


def test_an_untouched_task_comes_before_sharing_one():
    queue = WorkQueue(plan(config(tasks=(0, 1, 2), inits=range(4))))
    queue.groups[0].clear()
    working = Counter({1: 1})
    assert queue.take(0, working, 2.5, 5.0)[0].task_id == 2


def test_a_dead_workers_episodes_go_back_first_in_line():
    todo = plan(config(tasks=(0,), inits=range(3), guard="identity"))
    queue = WorkQueue(todo)
    group = queue.take(None, Counter(), None, None)
    queue.put_back([group[1].next_attempt()])  # the guarded arm crashed; its retry goes first
    again = queue.take(0, Counter(), None, None)
    assert [(s.init_index, s.arm, s.attempt) for s in again] == [(0, "guarded", 2)]
