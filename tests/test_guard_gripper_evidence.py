"""RCRM-Guard on a real gripper switch that a delay postponed, on the scripted expert's shipped calibration.

Measured (issue 13, action-delay@3, tasks 0 and 1, init 0): the delay line delivers the previous proposal's tail
first, so the expert's switch arrives at action 3 of a chunk; the calibrated late-switch rule (this backbone never
switches late) called it a flip, and the projection reverted it at every switch: both pairs lost. A gripper rule
alone, on a chunk the heuristics find ordinary, now acts only when re-draws disagree with the chunk."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.calibration import read
from harness.plugins.rcrm.params import RcrmParams
from harness.plugins.rcrm.shipped import SHIPPED_DIR

SHIPPED = SHIPPED_DIR / "scripted-libero_spatial.json.gz"
DELAY = 3


def _sign(g: float) -> float:
    return 1.0 if g > 0 else -1.0


def _switch(doc: dict) -> tuple[dict, int]:
    """The first clean chunk of the shipped calibration that switches the gripper at its first action, after a
    fully executed chunk that held the other sign for its last DELAY actions."""
    for ep in doc["episodes"]:
        chunks = ep["chunks"]
        for c in range(1, len(chunks)):
            prev, cur = np.asarray(chunks[c - 1]["actions"]), np.asarray(chunks[c]["actions"])
            if chunks[c - 1]["executed"] != len(prev) or chunks[c]["executed"] < len(cur) - DELAY:
                continue
            before = {_sign(g) for g in prev[-DELAY:, 6]}
            after = {_sign(g) for g in cur[:, 6]}
            if len(before) == 1 and len(after) == 1 and before != after:
                return ep, c
    raise AssertionError("the shipped calibration holds no switch at a chunk start")


@pytest.fixture(scope="module")
def scene():
    doc = read(SHIPPED)
    ep, c = _switch(doc)
    chunks = ep["chunks"]
    prev, cur = np.asarray(chunks[c - 1]["actions"]), np.asarray(chunks[c]["actions"])
    # What action-delay@3 delivers at this query: the proposals for the three steps before it (the previous
    # chunk's tail), then the first five of the new chunk. The switch now sits at action 3.
    delayed = np.vstack([prev[-DELAY:], cur[: len(cur) - DELAY]])
    return ep, c, delayed


@pytest.fixture(scope="module")
def loaded() -> RcrmGuard:
    g = RcrmGuard(RcrmParams())
    g.load(str(SHIPPED))  # replays the calibration's 1,672 clean chunks: once per module
    return g


def _guard(loaded: RcrmGuard, **opts) -> RcrmGuard:
    g = copy.deepcopy(loaded)
    g.params = replace(g.params, **opts)  # budget options only: the variant's switches are unchanged
    return g


def _obs(ch: dict) -> Observation:
    proprio = np.asarray(ch["proprio"], dtype=np.float64)
    return Observation(images={}, proprio=proprio, robot={"robot0_eef_pos": proprio[:3].copy()}, step=int(ch["step"]))


def _review_at_switch(guard: RcrmGuard, ep: dict, c: int, chunk: np.ndarray, requery) -> np.ndarray:
    """Replay the clean episode up to chunk c (so history and centering are the expert's), then review `chunk`."""
    guard.reset("task", EpisodeContext("libero_spatial", int(ep["task_id"]), "task", 0, 0, "guarded", 220))
    for ch in ep["chunks"][:c]:
        actions = np.asarray(ch["actions"], dtype=np.float64)
        out = guard.review(actions, _obs(ch), lambda a=actions: a.copy())
        for a in out[: int(ch["executed"])]:
            a = guard.before_execute(np.asarray(a), _obs(ch))
            guard.observe(a, _obs(ch))
    return guard.review(chunk.copy(), _obs(ep["chunks"][c]), requery)


def test_a_postponed_real_switch_runs_as_the_backbone_commanded_it(scene, loaded):
    ep, c, delayed = scene
    guard = _guard(loaded)
    assert guard.fitted.strict_switch, "the shipped calibration makes a late switch a reversal for this backbone"
    calls = []

    def requery() -> np.ndarray:  # a delay line re-drawn gives the same stale tail: the command is the backbone's
        calls.append(1)
        return delayed.copy()

    out = _review_at_switch(guard, ep, c, delayed, requery)
    d = guard.report()["decisions"][-1]
    assert d["received"]["rules"] == {"reversal": [3, 4, 5, 6, 7]}, "the strict rule objects to the switch"
    assert d["received"]["p"] > guard.params.false_alarm, "and the heuristics find the chunk ordinary"
    # The rule alone used to decide: the projection gave actions 3-7 the sign before the switch, postponing the
    # expert's grasp (or release) by five more steps at every switch.
    np.testing.assert_array_equal(out, delayed)
    assert not d["accepted"] and "re-draws command the gripper the same way" in d["why"]
    assert len(calls) == guard.params.votes and d["extra_queries"] == guard.params.votes


def test_a_late_flip_that_re_draws_disagree_with_is_still_repaired(scene, loaded):
    ep, c, delayed = scene
    # The same chunk, but re-draws (a fresh draw of a gripper-flip channel) hold the old sign throughout: the late
    # switch is then evidence of a corruption, and the guard repairs as before.
    held = delayed.copy()
    held[:, 6] = delayed[0, 6]
    out = _review_at_switch(_guard(loaded), ep, c, delayed, lambda: held.copy())
    assert (np.sign(out[:, 6]) == np.sign(delayed[0, 6])).all()


def test_a_switch_a_rule_clean_re_draw_confirms_is_not_projected_away(scene, loaded):
    # Measured (action-drop@3, task 6, init 1): a drop held action 0 at the previous command, so the expert's switch
    # came at action 1, a late switch for the strict rule. One re-draw (no drop) switched at action 0, another drew
    # the same drop: they disagree with the chunk, so the guard repaired, and chose the projection (lowest risk,
    # gripper held at the old sign for the whole chunk) over the clean re-draw. The grasp came 8 steps late, twice.
    ep, c, _ = scene
    chunks = ep["chunks"]
    prev, cur = np.asarray(chunks[c - 1]["actions"]), np.asarray(chunks[c]["actions"])
    dropped = cur.copy()
    dropped[0] = prev[-1]  # action-drop (hold): action 0 never arrived, the previous command repeats
    draws = iter([cur.copy(), dropped.copy()] * 4)
    guard = _guard(loaded)
    out = _review_at_switch(guard, ep, c, dropped, lambda: next(draws))
    d = guard.report()["decisions"][-1]
    assert "reversal" in d["received"]["rules"], "the strict rule objects to the switch at action 1"
    # a failing rule, not the clean p-value, set rho_before, and the record says so
    assert d["rho_before"] == 1.0 and d["risk_source"] == "clean p-value; rho_before 1: a hard rule fails"
    new = _sign(cur[0, 6])
    assert _sign(out[-1, 6]) == new, f"the switch survives the review ({d['chosen']}: {d['why']})"
    assert "confirmed by rule-clean re-draw" in d["why"]
    names = {cand["name"] for cand in d["candidates"]}
    assert "project" in names and d["chosen"] != "project", "the projection competed, and lost"


def test_without_a_re_draw_the_rule_alone_changes_nothing(scene, loaded):
    ep, c, delayed = scene
    guard = _guard(loaded, max_queries_step=0)
    out = _review_at_switch(guard, ep, c, delayed, lambda: pytest.fail("no budget: no re-draw"))
    np.testing.assert_array_equal(out, delayed)
    assert "no re-draw was possible" in guard.report()["decisions"][-1]["why"]


def test_a_chunk_that_holds_one_gripper_command_never_reaches_the_gripper_rules():
    # The scripted expert commands one gripper value for a whole chunk (plugins/scripted/control.py), so under a
    # stress that leaves the gripper alone (noise, bias, scale, clean) no chunk fails a gripper rule and the
    # re-draw check above never runs: on those families the guard decides exactly as before it.
    from harness.plugins.rcrm.features import History, Workspace, compute

    rng = np.random.default_rng(0)
    ws = Workspace(np.full(3, -5.0), np.full(3, 5.0))
    for trial in range(40):
        hist = History()
        for t in range(int(rng.integers(0, 20))):
            hist.push(np.r_[rng.uniform(-1, 1, 6), rng.choice([-1.0, 1.0])])
        chunk = np.c_[rng.uniform(-1, 1, (8, 6)), np.full(8, rng.choice([-1.0, 1.0]))]
        f = compute(chunk, hist, np.r_[0.0, 0.0, 1.0, 0, 0, 0, 0.04, -0.04], ws, 0.5, 8, strict_switch=True)
        assert not f.rule[:, 4].any(), (trial, hist.grip, chunk[0, 6])
