"""RCRM-Guard without the simulator: centering arithmetic, rules, cost bound, stressor blindness, learned channels,
calibration and variants, driven by a small kinematic stand-in for the arm."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.errors import UsageError
from harness.layers.guard import GuardLayer
from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.calibration import KIND, SCHEMA_VERSION, Reference, fit, read
from harness.plugins.rcrm.centering import ContextCenter, context_key
from harness.plugins.rcrm.channels import RewardCenter, neural_inputs
from harness.plugins.rcrm.features import RULES, History, Workspace, compute
from harness.plugins.rcrm.mlp import fit_mlp, load_model
from harness.plugins.rcrm.params import RcrmParams
from harness.plugins.rcrm.repair import Budget, project, vote
from harness.interfaces.params import parse_params
from harness.interfaces.policy import BackboneLayer, Query
from harness.infra.rng import keyed_generator
from harness.layers.stack import ActionStressLayer
from tests.guard_helpers import (  # noqa: F401 - calibration_file is a fixture
    START, FakeArm, _training_set, burst, calibrated, calibration_file, ctx, drive, make_guard, smooth)
from tests.guard_plugins import Blip, BlipParams, BlipTwin, ReachBackbone, TwinParams

# -- contextual centering ----------------------------------------------------------------------------------------


def test_centering_emits_raw_minus_mean_before_per_context():
    cc = ContextCenter()
    seq = [("a", 1.0), ("a", 3.0), ("b", 10.0), ("a", 5.0), ("b", 20.0)]
    seen = []
    for key, raw in seq:
        c = cc.center(key, raw)
        seen.append((c.key, c.mean_before, c.count, c.centered))
        cc.update(key, raw)
    assert seen == [("a", 0.0, 0, 1.0), ("a", 1.0, 1, 2.0), ("b", 0.0, 0, 10.0), ("a", 2.0, 2, 3.0),
                    ("b", 10.0, 1, 10.0)]
    assert cc.before("a") == (3.0, 3) and cc.before("b") == (15.0, 2)


def test_centering_priors_fall_back_to_coarser_keys_and_are_capped():
    priors = {"t0|open|b0": (4.0, 100), "*|closed|b1": (-2.0, 7), "*|*|*": (-1.0, 500)}
    cc = ContextCenter(priors, prior_count=2)
    c = cc.center("t0|open|b0", 7.0)
    assert (c.mean_before, c.count, c.centered) == (4.0, 2, 3.0)
    cc.update("t0|open|b0", 7.0)
    assert cc.before("t0|open|b0") == (5.0, 3)  # (4*2 + 7) / 3
    assert cc.before("t3|closed|b1") == (-2.0, 2)  # task unseen: the phase/bucket prior
    assert cc.before("t3|open|b9") == (-1.0, 2)  # nothing matches but the global prior
    off = ContextCenter(priors, prior_count=2, enabled=False)
    c = off.center("t0|open|b0", 7.0)
    assert (c.mean_before, c.centered) == (0.0, 7.0)


def test_context_key_parts():
    assert context_key(("task", "phase", "bucket"), 3, "closed", 85, 40) == "t3|closed|b2"
    assert context_key(("phase",), 3, "closed", 85, 40) == "*|closed|*"


def test_decision_records_store_the_centering_snapshot(calibration_file):
    g = calibrated(calibration_file, prior_count=16)
    rep, _, _ = drive(g, lambda arm, ep: burst(smooth(arm, ep), (ep, arm.step)), ep=3)
    assert rep["trace"], "every reviewed chunk leaves a trace entry"
    by_key: dict[str, list[dict]] = {}
    for t in rep["trace"]:
        assert t["centered"] == pytest.approx(t["raw"] - t["mean_before"], abs=2e-5)
        by_key.setdefault(t["key"], []).append(t)
    # Counts: the prior (capped at 16) plus every action executed in that context before the query.
    for key, entries in by_key.items():
        assert entries[0]["count"] == 16
        assert [e["count"] for e in entries] == [16 + 8 * i for i in range(len(entries))]
    d = next(d for d in rep["decisions"] if d["kind"] == "chunk")
    w = d["received"]["worst"]
    assert set(w) >= {"raw", "channels", "centered", "key", "count", "mean_before"}
    assert w["centered"] == pytest.approx(w["raw"] - w["mean_before"], abs=2e-5)
    assert set(w["channels"]) == {"rule", "heuristic"}


# -- rules ---------------------------------------------------------------------------------------------------------


def clean_chunk() -> np.ndarray:
    c = np.zeros((8, 7))
    c[:, 0] = 0.2
    c[:, 2] = -0.1
    c[:, 6] = -1.0
    return c


WS = Workspace(START - 0.3, START + 0.3)


def rules_of(chunk, hist=None, eef=START):
    f = compute(chunk, hist or History(), np.r_[eef, 0, 0, 0, 0.04, -0.04], WS, 0.5, 8)
    return {name: np.flatnonzero(f.rule[:, j] > 0).tolist() for j, name in enumerate(RULES)}


def test_rules_are_silent_on_clean_actions_and_a_real_switch():
    assert all(v == [] for v in rules_of(clean_chunk()).values())
    switch = clean_chunk()
    switch[3:, 6] = 1.0  # open -> close once: what a grasp looks like
    assert all(v == [] for v in rules_of(switch).values())


@pytest.mark.parametrize(
    "rule,corrupt",
    [
        ("nonfinite", lambda c: c.__setitem__((4, 1), np.nan)),
        ("bounds", lambda c: c.__setitem__((4, 0), 1.7)),
        ("gripper_invalid", lambda c: c.__setitem__((4, 6), -0.05)),
        ("reversal", lambda c: c.__setitem__((slice(4, 6), 6), 1.0)),
    ],
)
def test_each_rule_fires_on_its_input_only(rule, corrupt):
    c = clean_chunk()
    corrupt(c)
    hits = rules_of(c)
    assert 4 in hits[rule]
    assert all(v == [] for k, v in hits.items() if k != rule), hits


def test_workspace_rule_fires_on_a_target_outside_the_box():
    c = clean_chunk()
    c[4, 2] = -1.0  # 5 cm down, from 28 cm below the start: past the box's 30 cm
    hits = rules_of(c, eef=START + np.array([0, 0, -0.28]))
    assert hits["workspace"] == [4]
    assert all(v == [] for k, v in hits.items() if k != "workspace")


def test_reversal_rule_uses_the_executed_gripper_state():
    hist = History()
    for _ in range(20):
        hist.push(np.r_[np.zeros(6), 1.0])  # holding: closed for 20 steps
    c = clean_chunk()
    c[:, 6] = 1.0
    c[0:2, 6] = -1.0  # opens for two steps, then closes again
    assert rules_of(c, hist)["reversal"] == [0, 1]
    c[:, 6] = -1.0  # a release that stays released is not a reversal
    assert rules_of(c, hist)["reversal"] == []


# -- repair and cost -----------------------------------------------------------------------------------------------


def test_vote_recovers_a_chunk_from_a_corrupted_minority():
    clean = clean_chunk()
    a, b = clean.copy(), clean.copy()
    a[2, :6] = 0.9
    a[2, 6] = 1.0
    b[5, :3] = np.nan
    np.testing.assert_array_equal(vote([a, b, clean]), clean)


@pytest.mark.parametrize("per_step,per_episode,votes", [(4, 48, 2), (1, 5, 3), (3, 7, 2), (0, 10, 2), (16, 1000, 4)])
def test_cost_bound_is_never_exceeded(calibration_file, per_step, per_episode, votes):
    g = calibrated(calibration_file, max_queries_step=per_step, max_queries_episode=per_episode, votes=votes)
    bad = lambda arm, ep, number=0: burst(smooth(arm, ep), (ep, arm.step, number), p=0.9)  # noqa: E731
    rep, _, calls = drive(g, bad, bad, ep=1)
    assert max(calls.values(), default=0) <= per_step
    assert sum(calls.values()) <= per_episode
    assert rep["extra_queries"] == sum(calls.values())
    if per_step and per_episode:
        assert rep["extra_queries"] > 0, "a chunk that stays suspicious is re-queried while the budget lasts"


def test_budget_refuses_to_overspend():
    b = Budget(per_step=2, per_episode=3, latency_s=0.0)
    b.spend(0, 2)
    assert b.available(0) == 0 and b.available(8) == 1
    with pytest.raises(RuntimeError):
        b.spend(8, 2)


# -- stressor blindness ------------------------------------------------------------------------------------------


class Spy(RcrmGuard):
    """Records exactly what the guard is handed."""

    def reset(self, instruction, context):
        super().reset(instruction, context)
        self.seen = [("reset", instruction, context)]

    def review(self, chunk, obs, requery):
        self.seen.append(("review", type(chunk), np.asarray(chunk).tobytes(), obs.step, obs.proprio.tobytes(),
                          sorted(obs.images), obs.privileged))
        return super().review(chunk, obs, requery)


def run_stack(stressor) -> tuple[dict, list, np.ndarray]:
    backbone = ReachBackbone(None)
    guard = Spy(RcrmParams())
    guard.load(None)
    inner = BackboneLayer(backbone)
    layer = GuardLayer(ActionStressLayer(inner, [stressor]) if stressor is not None else inner, guard)
    layer.reset("pick it up", ctx())
    arm = FakeArm()
    executed = []
    while arm.step < 40:
        chunk = layer.act(arm.obs(), Query(arm.step, 0))
        for a in chunk:
            a = layer.before_execute(a, arm.obs())
            arm.apply(a)
            executed.append(a)
            layer.observe(a, arm.obs())
    rep = layer.report()
    rep.pop("added_latency_s")
    return rep, guard.seen, np.array(executed)


def test_the_guard_cannot_tell_which_stressor_delivered_a_chunk():
    a = run_stack(Blip(BlipParams(at=16, idx=(2, 3)), severity=3, run_seed=0))
    b = run_stack(BlipTwin(TwinParams(when=16, first=2, count=2), severity=5, run_seed=99))
    assert a[1] == b[1], "the guard's inputs differ between two stressors with the same effect"
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[2], b[2])
    assert a[0]["interventions"] == 1 and a[0]["decisions"][0]["received"]["rules"] == {"reversal": [2, 3]}
    assert "guardtest" not in json.dumps(a[0]) and "blip" not in json.dumps(a[0]).lower()


# -- learned channels ----------------------------------------------------------------------------------------------


def test_neural_channel_with_a_small_trained_mlp(tmp_path):
    x, y = _training_set(6, 0)
    model = fit_mlp(x, y, keyed_generator("mlp"), hidden=16, epochs=800, lr=0.5)
    path = tmp_path / "fail.npz"
    model.save(path)
    loaded = load_model(str(path), "neural")
    xt, yt = _training_set(2, 50)
    acc = float(np.mean((loaded(xt) > 0.5) == (yt > 0.5)))
    assert acc > 0.9, acc
    # Out of the box (no calibration) the failure predictor's probability is the risk: it flags in-bounds bursts
    # that no rule sees, and the plan fallback or the re-query vote repairs them.
    g = make_guard(neural=str(path), alpha=0.0, beta=0.0)
    g.load(None)
    assert g.center.active() == ["rule", "neural"]
    bad = lambda arm, ep: burst(smooth(arm, ep), (ep, arm.step), p=0.4)  # noqa: E731
    rep, executed, _ = drive(g, bad, lambda arm, ep, number: smooth(arm, ep), ep=7, steps=64)
    assert rep["flagged"] >= 4 and rep["interventions"] >= 4
    assert set(rep["interventions_by"]) <= {"plan", "vote", "sample"}
    assert all("neural" in d["received"]["worst"]["channels"] for d in rep["decisions"])
    clean_rep, _, _ = drive(make_guard(neural=str(path)), smooth, ep=7, steps=64)
    assert clean_rep["flagged"] <= 1


def test_value_channel_prefers_actions_towards_higher_value(tmp_path):
    goal = START + np.array([0.1, 0.0, -0.1])
    g = keyed_generator("value-data")
    states = np.hstack([START + g.uniform(-0.3, 0.3, size=(2000, 3)), np.zeros((2000, 3)), np.tile([0.04, -0.04], (2000, 1))])
    values = -np.linalg.norm(states[:, :3] - goal, axis=1)
    model = fit_mlp(states, values, keyed_generator("value-mlp"), output="linear", inputs="next_state", epochs=1500)
    path = tmp_path / "value.npz"
    model.save(path)
    rc = RewardCenter({"value": 1.0}, {"value": True}, value=load_model(str(path), "value"))
    proprio = np.r_[START, 0, 0, 0, 0.04, -0.04]
    towards, away = np.zeros((8, 7)), np.zeros((8, 7))
    towards[:, :3] = (goal - START) / np.linalg.norm(goal - START) * 0.5
    away[:, :3] = -towards[:, :3]
    ft = compute(towards, History(), proprio, None, 0.5, 8)
    fa = compute(away, History(), proprio, None, 0.5, 8)
    assert rc.raw(ft)[0].sum() > rc.raw(fa)[0].sum()


def test_bad_models_and_calibrations_are_usage_errors(tmp_path):
    with pytest.raises(UsageError, match="no such file"):
        load_model(str(tmp_path / "missing.npz"), "neural")
    with pytest.raises(UsageError, match=".npz file or module:factory"):
        load_model("weights.bin", "neural")
    with pytest.raises(UsageError, match="no such file"):
        RcrmGuard.check_params(RcrmParams(), str(tmp_path / "none.json"))
    (tmp_path / "x.json").write_text('{"type": "something else"}')
    with pytest.raises(UsageError, match="not an RCRM-Guard calibration"):
        read(tmp_path / "x.json")
    np.savez(tmp_path / "junk.npz", a=np.zeros(2))
    with pytest.raises(UsageError):
        load_model(str(tmp_path / "junk.npz"), "neural")


# -- calibration ---------------------------------------------------------------------------------------------------


def test_reference_p_values_are_conformal():
    ref = Reference.of([0.0, -1.0, -2.0, -3.0])
    assert ref.p_value(0.5) == 1.0
    assert ref.p_value(-1.0) == pytest.approx(4 / 5)
    assert ref.p_value(-3.0) == pytest.approx(2 / 5)
    assert ref.p_value(-3.0 - ref.tau) == pytest.approx(np.exp(-1) / 5)


def test_calibrated_false_alarms_on_fresh_clean_episodes_stay_near_the_rate(calibration_file):
    flagged = reviewed = changed = 0
    for ep in range(200, 212):
        rep, executed, _ = drive(calibrated(calibration_file, false_alarm=0.05), smooth, ep=ep)
        flagged += rep["flagged"]
        reviewed += rep["reviewed"]
        changed += rep["interventions"]
    assert reviewed == 12 * 20
    assert flagged / reviewed <= 0.05 + 0.04  # exchangeable clean episodes: ~5% flagged, with sampling slack
    assert changed <= flagged


def test_calibration_replays_under_each_variant(calibration_file):
    data = read(calibration_file)
    full = fit(data, RcrmParams(), make_guard().center)
    nocenter = fit(data, RcrmParams(variant="no-center"), make_guard(variant="no-center").center)
    assert full.calibrated and full.workspace is not None and full.dwell == 8
    assert full.meta["clean_rule_hits"] == 0
    # Centering moves the reference towards 0: the clean median is closer to 0 than with raw totals.
    assert abs(full.chunk_ref.quantile(0.5)) <= abs(nocenter.chunk_ref.quantile(0.5)) + 1e-9
    for ep in data["episodes"]:
        for ch in ep["chunks"]:
            t = np.asarray(ch["proprio"][:3]) + np.asarray(ch["actions"])[: ch["executed"], :3] * 0.05
            assert (full.workspace.excess(t) == 0).all()


def test_calibration_lowers_the_dwell_below_any_clean_reversal():
    chunks = []
    for i in range(24):
        a = np.zeros((8, 7))
        a[:, 6] = -1.0
        if i == 5:
            a[2:5, 6] = 1.0  # this backbone really does close for three steps and reopen
        chunks.append({"step": 8 * i, "proprio": [*START, 0, 0, 0, 0.04, -0.04], "actions": a.tolist(), "executed": 8})
    doc = {"type": KIND, "schema_version": SCHEMA_VERSION, "episodes": [{"task_id": 0, "chunks": chunks}]}
    fitted = fit(doc, RcrmParams(gripper_dwell=8), make_guard().center)
    assert fitted.dwell == 3 and fitted.meta["clean_rule_hits"] == 0


# -- variants ------------------------------------------------------------------------------------------------------


def test_variants_do_what_they_say(calibration_file):
    bad = lambda arm, ep, number=0: burst(smooth(arm, ep), (ep, arm.step, number), p=0.3)  # noqa: E731
    rep, _, calls = drive(calibrated(calibration_file, variant="requery-only", votes=2), bad, bad, ep=2, steps=80)
    assert rep["channels"] == [] and sum(calls.values()) == 2 * 10  # two re-queries at each of the 10 queries
    oob = lambda arm, ep: smooth(arm, ep) * np.array([3, 3, 3, 1, 1, 1, 1])  # noqa: E731
    rep, executed, calls = drive(calibrated(calibration_file, variant="clip-only"), oob, ep=2, steps=80)
    assert not calls and np.abs(executed).max() <= 1.0 and rep["interventions_by"] == {"clip": rep["interventions"]}
    rep, executed, _ = drive(calibrated(calibration_file, variant="record"), oob, ep=2, steps=80)
    assert rep["interventions"] == 0 and rep["flagged"] > 0 and np.abs(executed).max() > 1.0  # seen, left alone
    assert len(rep["calibration"]["chunks"]) == 10 and sum(c["executed"] for c in rep["calibration"]["chunks"]) == 80
    rep, _, _ = drive(calibrated(calibration_file, variant="no-rule"), oob, ep=2, steps=80)
    assert rep["channels"] == ["heuristic"]
    assert all(not d.get("received", {}).get("rules") for d in rep["decisions"])
    rep, _, _ = drive(calibrated(calibration_file, variant="no-center"), bad, ep=2, steps=80)
    assert all(t["mean_before"] == 0.0 for t in rep["trace"])


def test_out_of_the_box_only_rules_trigger():
    g = make_guard()
    g.load(None)
    bad = lambda arm, ep: burst(smooth(arm, ep), (ep, arm.step), p=0.3)  # noqa: E731
    rep, _, _ = drive(g, bad, ep=4, steps=80)
    assert rep["calibrated"] is False and rep["channels"] == ["rule"]
    assert rep["flagged"] == 0, "in-bounds bursts break no rule: without calibration nothing else can flag them"
    rep, executed, _ = drive(make_guard(), lambda arm, ep: smooth(arm, ep) * 4, ep=4, steps=80)
    assert rep["interventions"] > 0 and np.abs(executed).max() <= 1.0


def test_reversal_rule_leaves_an_ambiguous_trailing_pattern_alone():
    hist = History()
    for _ in range(20):
        hist.push(np.r_[np.zeros(6), 1.0])
    c = clean_chunk()
    c[:, 6] = -1.0
    c[6:, 6] = 1.0  # released for six steps, closed for the last two: a release hit by a flip, or a long flip?
    assert rules_of(c, hist)["reversal"] == []
    c[:, 6] = 1.0
    c[3, 6] = -1.0  # a single open step inside a closed chunk: unambiguous
    assert rules_of(c, hist)["reversal"] == [3]


def test_reversal_rule_flags_the_flip_not_the_grasp_it_splits():
    # Measured (issue 13, action-burst@3, task 0 init 0): the expert closes the gripper for a whole chunk and a burst
    # opens one action of it. Judged all at once, both short runs were "reversals", and projecting them kept the
    # gripper open against the grasp; the single open step is the corruption.
    hist = History()
    for _ in range(20):
        hist.push(np.r_[np.zeros(6), -1.0])  # open
    c = clean_chunk()
    c[:, 6] = 1.0  # the grasp
    c[6, 6] = -1.0  # the burst
    assert rules_of(c, hist)["reversal"] == [6]
    projected = project(compute(c, hist, np.r_[START, 0, 0, 0, 0.04, -0.04], WS, 0.5, 8), hist, WS, 0.5, 8, START)
    assert (projected[:, 6] == 1.0).all(), "the repair keeps the grasp and undoes only the flip"
    c[3, 6] = -1.0  # two separate single-step flips inside the grasp: both, and nothing else
    assert rules_of(c, hist)["reversal"] == [3, 6]


def test_a_late_switch_is_a_reversal_only_for_a_backbone_calibrated_never_to_switch_late():
    hist = History()
    for _ in range(20):
        hist.push(np.r_[np.zeros(6), 1.0])
    c = clean_chunk()
    c[:, 6] = 1.0
    c[6:, 6] = -1.0  # opens for the last two actions of a closed chunk: a real release or a flip
    proprio = np.r_[START, 0, 0, 0, 0.04, -0.04]
    lenient = compute(c, hist, proprio, WS, 0.5, 8, strict_switch=False)
    strict = compute(c, hist, proprio, WS, 0.5, 8, strict_switch=True)
    assert not lenient.rule[:, 4].any() and lenient.heur[6, -1] == 1.0
    assert np.flatnonzero(strict.rule[:, 4]).tolist() == [6, 7]
    # Calibrated on chunks that never switch late (1000+ actions), the guard turns strict; with one late switch
    # among its clean chunks it would not.
    chunks = []
    for i in range(130):
        a = np.zeros((8, 7))
        a[:, 6] = 1.0 if (i // 10) % 2 else -1.0  # switches only at chunk starts
        chunks.append({"step": 8 * i, "proprio": proprio.tolist(), "actions": a.tolist(), "executed": 8})
    doc = {"type": KIND, "schema_version": SCHEMA_VERSION, "episodes": [{"task_id": 0, "chunks": chunks}]}
    assert fit(doc, RcrmParams(), make_guard().center).strict_switch is True
    chunks[7]["actions"][7][6] = 1.0
    assert fit(doc, RcrmParams(), make_guard().center).strict_switch is False
