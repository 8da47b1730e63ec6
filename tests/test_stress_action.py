"""Action-channel stressors: common random numbers across arms, runs and re-queries; each fault measured."""

from __future__ import annotations

import numpy as np
import pytest

from harness.interfaces.backbone import DUMMY_ACTION, Backbone, BackboneSpec, EpisodeContext, Observation
from harness.pipeline.episode import run_episode
from harness.interfaces.guard import Guard
from harness.interfaces.params import NoParams, parse_params
from harness.interfaces.policy import BackboneLayer, Query
from harness.layers.stack import build_stack
from harness.interfaces.stressor import ActionStressor, ObservationStressor, severity_table
from harness.stress.action import ActionBurst, ActionDrop, ActionNoise, GripperFlip
from harness.stress.action_preset import ActionPreset
from harness.stress.action_systematic import ActionBias, ActionDelay, ActionScale
from harness.stress.observation import ProprioNoise

ACTION_STRESSORS = (ActionPreset, ActionNoise, ActionBurst, GripperFlip, ActionBias, ActionDrop, ActionDelay, ActionScale)
TRANSIENT = (ActionPreset, ActionNoise, ActionBurst, GripperFlip, ActionDrop)


def make(cls, severity: int | None = None, arm: str = "unguarded", seed: int = 0, **overrides):
    base = parse_params(cls.Params, cls.severities[severity], owner=cls.name) if severity is not None else None
    params = parse_params(cls.Params, overrides, owner=cls.name, base=base)
    s = cls(params, severity=severity, run_seed=seed)
    s.begin_episode(EpisodeContext("libero_spatial", 0, "t", 3, seed, arm, 220))
    return s


def proposal(step: int, k: int = 8) -> np.ndarray:
    """A backbone-like chunk whose values depend on the step they are for."""
    t = step + np.arange(k)
    chunk = np.zeros((k, 7))
    chunk[:, 0] = 0.4 * np.sin(t / 5)
    chunk[:, 1] = 0.4 * np.cos(t / 7)
    chunk[:, 2] = -0.2
    chunk[:, 6] = np.where((t // 20) % 2 == 0, -1.0, 1.0)
    chunk.setflags(write=False)
    return chunk


def deliver(s, step: int, number: int = 0, k: int = 8) -> np.ndarray:
    return s.stress_action(proposal(step, k), Query(step, number))


@pytest.mark.parametrize("cls", ACTION_STRESSORS, ids=lambda c: c.name)
def test_same_realisation_across_arms_runs_and_requeries(cls):
    plain = make(cls, 5, arm="unguarded")
    rerun = make(cls, 5, arm="unguarded")
    guarded = make(cls, 5, arm="guarded")
    steps = range(0, 96, 8)
    a = [deliver(plain, t) for t in steps]
    b = [deliver(rerun, t) for t in steps]
    c, extra = [], []
    for t in steps:
        c.append(deliver(guarded, t))
        if t % 16 == 0:  # the guard re-queries twice at every other query
            extra.append((deliver(guarded, t), deliver(guarded, t, 1), deliver(guarded, t, 2)))
    for x, y, z in zip(a, b, c):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    assert any(not np.array_equal(x, proposal(t)) for x, t in zip(a, steps)), "severity 5 changed nothing"
    # the same (step, number) gives the same draw even after other queries
    assert all(np.array_equal(again, c[i * 2]) for i, (again, _, _) in enumerate(extra))
    if cls in TRANSIENT:
        assert any(not np.array_equal(r1, r0) for r0, r1, _ in extra), "a re-query must draw a fresh realisation"
        assert any(not np.array_equal(r1, r2) for _, r1, r2 in extra)
    # another run seed is another realisation
    other = make(cls, 5, seed=1)
    if cls in TRANSIENT:
        assert any(not np.array_equal(deliver(other, t), x) for t, x in zip(steps, a))


@pytest.mark.parametrize("cls", ACTION_STRESSORS, ids=lambda c: c.name)
def test_realisation_per_step_not_per_chunk(cls):
    """A guard that cuts a chunk short moves the next query; the action at each step must still see the same
    corruption as in the arm that executed whole chunks."""
    whole, split = make(cls, 5), make(cls, 5)
    long = np.concatenate([deliver(whole, t, k=8) for t in range(0, 64, 8)])
    short = np.concatenate([deliver(split, t, k=4) for t in range(0, 64, 4)])
    np.testing.assert_array_equal(long, short)


@pytest.mark.parametrize("cls", ACTION_STRESSORS, ids=lambda c: c.name)
def test_severity_zero_is_the_identity_and_output_is_in_bounds(cls):
    s = make(cls, 0)
    for t in range(0, 64, 8):
        np.testing.assert_array_equal(deliver(s, t), proposal(t))
    assert s.report()["events"] == {}
    loud = make(cls, 5)
    for t in range(0, 200, 8):
        out = deliver(loud, t)
        assert out.shape == (8, 7) and np.all(np.abs(out) <= 1.0)


def test_burst_probability_is_the_fraction_corrupted():
    n, p = 4000, 0.2
    s = make(ActionBurst, p=p, length=1)
    out = np.concatenate([deliver(s, t) for t in range(0, n, 8)])
    src = np.concatenate([proposal(t) for t in range(0, n, 8)])
    changed = np.flatnonzero(np.any(out != src, axis=1))
    sigma = np.sqrt(n * p * (1 - p))
    assert abs(len(changed) - n * p) < 4 * sigma, len(changed)
    report = s.report()
    assert report["events"]["corrupted"] == len(changed)
    assert report["event_steps"]["corrupted"] == changed[: len(report["event_steps"]["corrupted"])].tolist()
    assert np.all(np.abs(out) <= 1.0) and set(np.unique(out[changed, 6])) <= {-1.0, 1.0}
    # bursts of 3: about 1-(1-p)^3 of the actions
    s3 = make(ActionBurst, p=0.1, length=3)
    out3 = np.concatenate([deliver(s3, t) for t in range(0, n, 8)])
    frac = np.mean(np.any(out3 != src, axis=1))
    assert abs(frac - (1 - 0.9**3)) < 0.03, frac


def test_noise_has_the_configured_std_on_chosen_axes():
    s = make(ActionNoise, std=0.05, axes="0,2")
    out = np.concatenate([deliver(s, t) for t in range(0, 4000, 8)])
    src = np.concatenate([proposal(t) for t in range(0, 4000, 8)])
    d = out - src
    np.testing.assert_allclose(d[:, [0, 2]].std(axis=0), 0.05, rtol=0.06)
    assert np.abs(d[:, [0, 2]].mean(axis=0)).max() < 0.005
    assert np.all(d[:, [1, 3, 4, 5, 6]] == 0)


def test_flips_invert_the_gripper_for_length_steps():
    s = make(GripperFlip, p=0.05, length=4)
    out = np.concatenate([deliver(s, t) for t in range(0, 2000, 8)])
    src = np.concatenate([proposal(t) for t in range(0, 2000, 8)])
    flipped = out[:, 6] != src[:, 6]
    np.testing.assert_array_equal(out[flipped, 6], -src[flipped, 6])
    np.testing.assert_array_equal(out[:, :6], src[:, :6])
    assert abs(flipped.mean() - (1 - 0.95**4)) < 0.04
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, flipped.astype(int), 0])))[::2]
    assert runs.min() >= 4  # a flip lasts `length` steps (overlapping flips last longer)


def test_drop_hold_repeats_last_delivered_and_zero_sends_zeros():
    hold = make(ActionDrop, p=0.3, mode="hold")
    out = np.concatenate([deliver(hold, t) for t in range(0, 800, 8)])
    src = np.concatenate([proposal(t) for t in range(0, 800, 8)])
    dropped = hold.report()["event_steps"]["dropped"]
    assert 0.25 < len(dropped) / 800 < 0.35
    for step in dropped:
        expected = out[step - 1] if step > 0 else DUMMY_ACTION
        np.testing.assert_array_equal(out[step], expected)
    kept = np.setdiff1d(np.arange(800), dropped)
    np.testing.assert_array_equal(out[kept], src[kept])
    zero = make(ActionDrop, p=0.3, mode="zero")
    outz = np.concatenate([deliver(zero, t) for t in range(0, 800, 8)])
    np.testing.assert_array_equal(outz[zero.report()["event_steps"]["dropped"]], 0.0)


def test_delay_delivers_the_proposal_of_k_steps_earlier():
    s = make(ActionDelay, steps=3)
    out = np.concatenate([deliver(s, t) for t in range(0, 80, 8)])
    src = np.concatenate([proposal(t) for t in range(0, 80, 8)])
    np.testing.assert_array_equal(out[3:], src[:-3])
    np.testing.assert_array_equal(out[:3], np.tile(DUMMY_ACTION, (3, 1)))
    # a re-query sees the same stale tail and leaves the loop's history alone
    s2 = make(ActionDelay, steps=3)
    deliver(s2, 0)
    np.testing.assert_array_equal(deliver(s2, 8), out[8:16])
    other = np.clip(proposal(8) + 0.25, -1, 1)  # the guard's re-query at step 8 proposes something else
    requery = s2.stress_action(other, Query(8, 1))
    np.testing.assert_array_equal(requery[:3], src[5:8])
    np.testing.assert_array_equal(requery[3:], other[:5])
    np.testing.assert_array_equal(deliver(s2, 16), out[16:24])


def test_bias_and_scale_are_exact_and_clipped():
    bias = make(ActionBias, bias=0.3, axes="0,1")
    out = deliver(bias, 0)
    src = proposal(0)
    np.testing.assert_allclose(out[:, :2], np.clip(src[:, :2] + 0.3, -1, 1))
    np.testing.assert_array_equal(out[:, 2:], src[:, 2:])
    scale = make(ActionScale, factor=2.0, axes="0")
    out = deliver(scale, 0)
    np.testing.assert_allclose(out[:, 0], np.clip(2 * src[:, 0], -1, 1))
    # a value the stressor did not touch passes as it came, even out of bounds (the backbone's fault stays visible)
    wild = np.array(src)
    wild[:, 3] = 1.5
    np.testing.assert_array_equal(scale.stress_action(wild, Query(8))[:, 3], 1.5)


def test_preset_part_equals_the_standalone_stressor():
    preset = make(ActionPreset, 0, burst_p=0.15, burst_len=2)
    alone = make(ActionBurst, p=0.15, length=2)
    for t in range(0, 400, 8):
        np.testing.assert_array_equal(deliver(preset, t), deliver(alone, t))
    assert preset.report()["events"]["corrupted"] == alone.report()["events"]["corrupted"] > 0
    assert preset.report()["parts"] == ["action-burst"]


class QueryFlip(ActionStressor):
    """Flips the gripper of a random third of the chunk, noting the steps: the query comes as an argument."""

    name = "query-flip"
    version = "1.0"
    severities = severity_table()

    def action(self, chunk, rng, query):
        out = np.array(chunk)
        flip = rng.random(len(out)) < 0.3
        out[flip, 6] *= -1
        for i in np.flatnonzero(flip):
            self.note("flipped" if query.number == 0 else "flipped@requery", query.step + int(i))
        return out


class FirstInterfaceFlip(ActionStressor):
    """The same stressor written to the first interface (two arguments, the query read from `self.query`), as
    published plugins may still be."""

    name = "query-flip"
    version = "1.0"
    severities = severity_table()

    def action(self, chunk, rng):
        out = np.array(chunk)
        flip = rng.random(len(out)) < 0.3
        out[flip, 6] *= -1
        for i in np.flatnonzero(flip):
            self.note("flipped" if self.query.number == 0 else "flipped@requery", self.query.step + int(i))
        return out


def test_a_stressor_written_to_the_first_interface_still_sees_each_query():
    assert FirstInterfaceFlip.legacy_query and not QueryFlip.legacy_query and not ActionNoise.legacy_query
    new, old = make(QueryFlip), make(FirstInterfaceFlip)
    for step in range(0, 64, 8):
        for number in (0, 1):
            np.testing.assert_array_equal(deliver(new, step, number), deliver(old, step, number))
    assert new.report()["events"] == old.report()["events"] and new.report()["events"]["flipped@requery"] > 0
    assert new.report()["event_steps"] == old.report()["event_steps"]
    assert max(old.report()["event_steps"]["flipped"]) > 8  # the steps came from each query, not from step 0

    class FirstInterfaceObservation(ObservationStressor):
        name = "first-interface-observation"
        version = "1.0"
        severities = severity_table()

        def observation(self, obs, rng):
            return obs

    assert FirstInterfaceObservation.legacy_query and not ProprioNoise.legacy_query


# --- in a real episode, through the real layers ---------------------------------------------------------------------


class Wave(Backbone):
    """Chunks of 8 that depend on the step and on the proprio reading (so observation noise shows in actions)."""

    name = "wave"
    version = "1.0"

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=8, cameras=(), proprio=True)

    def act(self, obs: Observation) -> np.ndarray:
        chunk = np.array(proposal(obs.step))
        chunk[:, 1] += 2.0 * obs.proprio[0]  # proprio noise moves y
        return np.clip(chunk, -1, 1)


class RequeryGuard(Guard):
    """Re-queries twice at every `every`-th step it reviews, keeps the original chunk, remembers everything."""

    name = "test-requery"
    version = "1.0"

    def __init__(self, every: int = 0) -> None:
        super().__init__(NoParams())
        self.every = every
        self.seen: dict[tuple[int, int], np.ndarray] = {}

    def review(self, chunk, obs, requery):
        self.seen[(obs.step, 0)] = np.array(chunk)
        if self.every and obs.step % self.every == 0:
            for n in (1, 2):
                self.seen[(obs.step, n)] = np.array(requery())
        return chunk


@pytest.fixture(scope="module")
def env(spatial_suite):
    e = spatial_suite.make_env(0)
    yield e
    e.close()


def _episode(suite, env, arm: str, guard_every: int, stressors, max_steps: int = 48, keep=False):
    backbone = Wave(NoParams())
    guard = RequeryGuard(guard_every)
    layer, _ = build_stack(BackboneLayer(backbone, keep_proposals=keep), stressors, guard)
    ctx = EpisodeContext(suite.name, 0, suite.task(0).name, 2, 0, arm, max_steps)
    out = run_episode(env, layer, ctx, suite.init_states(0)[2], "task", backbone.spec())
    assert out.error is None, out.error
    return out, guard


def _stressors():
    return [make(ActionPreset, 5), make(ProprioNoise, 5)]


def test_paired_arms_share_every_realisation_in_a_real_episode(spatial_suite, env):
    plain, g0 = _episode(spatial_suite, env, "unguarded", 0, _stressors())
    again, g1 = _episode(spatial_suite, env, "unguarded", 0, _stressors())
    guarded, g2 = _episode(spatial_suite, env, "guarded", 16, _stressors())
    # across runs: identical
    assert plain.actions_digest == again.actions_digest
    # across arms, with extra queries in one: every chunk the loop's own queries got is identical ...
    assert sorted(g0.seen) == sorted(k for k in g2.seen if k[1] == 0)
    for key, chunk in g0.seen.items():
        np.testing.assert_array_equal(chunk, g2.seen[key])
    # ... so the guard that keeps the original chunks executes exactly what the unguarded arm executed
    assert guarded.actions_digest == plain.actions_digest
    # a re-query reads the step's (corrupted) sensor reading again, so this deterministic backbone is not called
    # again; what is fresh is the action channel's draw
    assert guarded.backbone_queries == plain.backbone_queries
    fresh = [k for k in g2.seen if k[1] > 0]
    assert fresh and all(not np.array_equal(g2.seen[k], g2.seen[(k[0], 0)]) for k in fresh)
    report = {r["name"]: r for r in guarded.stress}
    assert report["action"]["events"].get("corrupted@requery", 0) > 0
    assert {r["name"]: r["events"].get("corrupted") for r in plain.stress} == {
        r["name"]: r["events"].get("corrupted") for r in guarded.stress
    }


def test_recorded_corruptions_are_the_executed_differences(spatial_suite, env):
    s = make(ActionBurst, p=0.2, length=1)
    out, _ = _episode(spatial_suite, env, "unguarded", 0, [s], max_steps=160, keep=True)
    proposed = np.concatenate([p[2] for p in out.proposals])[: out.steps]
    differs = np.flatnonzero(np.any(out.executed != proposed, axis=1)).tolist()
    (entry,) = out.stress
    assert entry["events"]["corrupted"] == len(differs)
    assert entry["event_steps"]["corrupted"] == differs
    assert 0.1 * out.steps < len(differs) < 0.3 * out.steps
