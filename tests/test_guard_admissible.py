"""The guard never emits what it exists to prevent: every repair candidate is admissible before it is scored.

A property test over random chunks (NaN, inf, far out of bounds, gripper commands near zero) and random re-query
samples, for every variant that repairs: each candidate the guard scores, each chunk it returns changed, and each
action it replaces just before execution is finite, inside [-1, 1] and a gripper command robosuite reads.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.repair import admissible, is_admissible, plan_fallback, project, vote
from harness.plugins.rcrm.features import History, Workspace, compute
from harness.plugins.rcrm.params import VARIANTS
from tests.guard_helpers import START, FakeArm, calibrated, calibration_file, ctx, make_guard  # noqa: F401

REPAIRING = [v for v in VARIANTS if v != "record"]
GRIPPER_MIN = 0.5

values = st.one_of(
    st.floats(-1.0, 1.0),
    st.floats(-50.0, 50.0),
    st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1.0, -1.0, 1.0000001, 0.1, -0.2]),
)
chunks = st.integers(1, 8).flatmap(lambda k: st.lists(st.lists(values, min_size=7, max_size=7), min_size=k, max_size=k))


def as_array(rows: list[list[float]]) -> np.ndarray:
    return np.array(rows, dtype=np.float64)


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def test_admissible_says_no_to_what_it_must_refuse():
    assert is_admissible(np.array([[0.1, 0, 0, 0, 0, 0, -1.0]]), GRIPPER_MIN)
    for bad in ([1.2, 0, 0, 0, 0, 0, -1], [np.nan, 0, 0, 0, 0, 0, -1], [0, 0, 0, 0, 0, 0, 0.1],
                [0, 0, 0, 0, 0, 0, 0.0], [0, 0, 0, 0, 0, 0, 2.0], [0, 0, 0, 0, 0, 0, np.inf]):
        assert not is_admissible(np.array([bad]), GRIPPER_MIN), bad


@settings(max_examples=200, deadline=None)
@given(rows=chunks, prev=st.sampled_from([-1.0, 1.0]))
def test_every_repair_function_composed_with_admissible_is_admissible(rows, prev):
    chunk = as_array(rows)
    hist = History()
    hist.grip = prev
    ws = Workspace.around(START)
    f = compute(chunk, hist, np.r_[START, 0, 0, 0, 0.04, -0.04], ws, GRIPPER_MIN, 8, False)
    proposals = [project(f, hist, ws, GRIPPER_MIN, 8, START), vote([chunk, chunk[::-1]])]
    planned = plan_fallback(f, np.arange(len(chunk)) % 2 == 0)
    if planned is not None:
        proposals.append(planned)
    for proposal in proposals:
        fixed = admissible(proposal, prev, GRIPPER_MIN)
        assert is_admissible(fixed, GRIPPER_MIN)
        # and it changes nothing an admissible action already was
        ok = np.array([is_admissible(r[None, :], GRIPPER_MIN) for r in proposal])
        assert np.array_equal(fixed[ok], proposal[ok])


@pytest.mark.parametrize("variant", REPAIRING)
@pytest.mark.parametrize("with_calibration", [False, True], ids=["uncalibrated", "calibrated"])
def test_every_candidate_the_guard_scores_is_admissible(variant, with_calibration, calibration_file):  # noqa: F811
    guard = calibrated(calibration_file, variant=variant) if with_calibration else make_guard(variant=variant)
    if not with_calibration:
        guard.load(None)
    scored: list[np.ndarray] = []
    original = guard._candidate

    def spy(kind, name, chunk, proprio, key, queries):
        cand = original(kind, name, chunk, proprio, key, queries)
        scored.append(cand.ev.chunk)
        return cand

    guard._candidate = spy  # type: ignore[method-assign]

    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(received=chunks, samples=st.lists(chunks, min_size=1, max_size=6), step=st.integers(0, 150))
    def check(received, samples, step):
        guard.reset("pick it up", ctx())
        arm = FakeArm()
        arm.step = step
        chunk = as_array(received)
        pool = [as_array(s) for s in samples]

        def requery() -> np.ndarray:
            return pool[len(scored) % len(pool)]

        scored.clear()
        out = np.asarray(guard.review(chunk, arm.obs(), requery), dtype=np.float64)
        for cand in scored:
            assert is_admissible(cand, guard.params.gripper_min), (variant, cand)
        assert same(out, chunk) or is_admissible(out, guard.params.gripper_min), (variant, chunk, out)
        for a in out:
            executed = np.asarray(guard.before_execute(a, arm.obs()), dtype=np.float64)
            assert same(executed, a) or is_admissible(executed[None, :], guard.params.gripper_min), (variant, a)
            guard.observe(executed, arm.obs())
            arm.apply(np.nan_to_num(executed))

    check()


def test_a_guard_that_repairs_never_returns_an_out_of_bounds_vote(calibration_file):  # noqa: F811
    """The regression: a vote over samples that all overshoot once was out of bounds (BadAction under `fail`)."""
    guard = calibrated(calibration_file, variant="requery-only")
    guard.reset("pick it up", ctx())
    arm = FakeArm()
    over = np.tile([0.2, 0.0, 1.4, 0.0, 0.0, 0.0, -1.0], (8, 1))
    out = guard.review(over, arm.obs(), lambda: over + 0.01)
    assert is_admissible(out, guard.params.gripper_min) and np.all(out[:, 2] == 1.0)
    assert isinstance(guard, RcrmGuard)
