"""The bounds rule learns a backbone's clean overshoot: a policy that regresses its gripper onto +-1 commands 1.04 on
clean chunks (robosuite clips it exactly as it clips 1.0), and a rule that fires on every clean chunk flags, and
"repairs", every chunk of a clean episode (found on the ACT policy trained by scripts/learned_policy_recipe.sh)."""

from __future__ import annotations

import numpy as np

from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.calibration import KIND, SCHEMA_VERSION, fit
from harness.plugins.rcrm.features import RULES, History, Workspace, compute
from harness.plugins.rcrm.params import RcrmParams
from harness.interfaces.params import parse_params

PROPRIO = np.array([-0.21, 0.0, 1.17, 0, 0, 0, 0.04, -0.04])
WS = Workspace.around(PROPRIO[:3])
BOUNDS = RULES.index("bounds")


def chunk(grip: float, x: float = 0.2) -> np.ndarray:
    a = np.zeros((8, 7))
    a[:, 0] = x
    a[:, 6] = grip
    return a


def doc_of(grip: float) -> dict:
    chunks = [{"step": 8 * i, "proprio": PROPRIO.tolist(), "actions": chunk(grip if i % 2 else -grip).tolist(),
               "executed": 8} for i in range(30)]
    return {"type": KIND, "schema_version": SCHEMA_VERSION, "episodes": [{"task_id": 0, "chunks": chunks}]}


def center():
    return RcrmGuard(parse_params(RcrmParams, {}, owner="rcrm")).center


def test_the_bounds_rule_tolerates_exactly_the_clean_overshoot():
    fitted = fit(doc_of(1.04), RcrmParams(), center())
    assert fitted.bounds_tol is not None
    assert np.isclose(fitted.bounds_tol[6], 0.04) and np.allclose(fitted.bounds_tol[:6], 0.0)
    assert fitted.meta["clean_rule_hits"] == 0  # without the tolerance every clean action would hit the rule
    assert "bounds_tolerance" in fitted.describe()
    at = lambda a: compute(a, History(), PROPRIO, WS, 0.5, 4, bounds_tol=fitted.bounds_tol).rule[:, BOUNDS]  # noqa: E731
    assert not at(chunk(1.04)).any()  # what the clean chunks did
    assert np.allclose(at(chunk(1.5)), 0.46)  # beyond it the rule measures the excess past the tolerance
    assert np.allclose(at(chunk(1.0, x=1.2)), 0.2)  # an axis that never overshot clean stays exact
    # Without a calibration (or with one that never overshot) the rule is exact, as before.
    exact = compute(chunk(1.04), History(), PROPRIO, WS, 0.5, 4).rule[:, BOUNDS]
    assert np.allclose(exact, 0.04)


def test_a_backbone_that_never_overshoots_keeps_the_exact_rule():
    fitted = fit(doc_of(1.0), RcrmParams(), center())
    assert fitted.bounds_tol is None and "bounds_tolerance" not in fitted.describe()


def test_a_weak_clean_gripper_command_lowers_the_gripper_threshold_and_stays_a_close():
    from harness.plugins.rcrm.repair import admissible

    doc = doc_of(1.0)
    doc["episodes"][0]["chunks"][3]["actions"][1][6] = 0.32  # on its way from open to close, as ACT switches
    fitted = fit(doc, RcrmParams(gripper_min=0.5), center())
    assert np.isclose(fitted.gripper_min, 0.32) and fitted.meta["clean_rule_hits"] == 0
    assert fitted.describe()["gripper_min"] == 0.32
    gi = RULES.index("gripper_invalid")
    weak = chunk(-1.0)
    weak[1:, 6] = [0.32, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    assert not compute(weak, History(), PROPRIO, WS, fitted.gripper_min, 4).rule[:, gi].any()
    assert compute(weak, History(), PROPRIO, WS, 0.5, 4).rule[1, gi] > 0  # the parameter alone flags it
    # and the repair keeps it what robosuite reads it as, a close, where the parameter made it the open before it
    assert admissible(weak, -1.0, fitted.gripper_min)[1, 6] > 0 and admissible(weak, -1.0, 0.5)[1, 6] < 0
    assert fit(doc_of(1.0), RcrmParams(gripper_min=0.5), center()).gripper_min is None
