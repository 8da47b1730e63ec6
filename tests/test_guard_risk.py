"""Risk as the seed paper defines it: with a failure predictor, rho is its probability and a repair is applied only
when rho(original) - rho(repair) >= risk_threshold within C_max; `rcrm-harness audit` checks every repair."""

from __future__ import annotations

import json

import numpy as np

from harness.plugins.rcrm.mlp import fit_mlp
from harness.plugins.rcrm.params import RcrmParams
from harness.interfaces.params import parse_params
from harness.infra.rng import keyed_generator
from tests.conftest import run_cli
from tests.guard_helpers import _training_set, burst, calibration_file, drive, make_guard, smooth  # noqa: F401


def _predictor(tmp_path) -> str:
    x, y = _training_set(6, 0)
    path = tmp_path / "fail.npz"
    fit_mlp(x, y, keyed_generator("mlp"), hidden=16, epochs=800, lr=0.5).save(path)
    return str(path)


def test_with_a_failure_predictor_rho_is_its_probability_and_repairs_lower_it(tmp_path, calibration_file):  # noqa: F811
    threshold = 0.2
    g = make_guard(neural=_predictor(tmp_path), risk_threshold=threshold, log_limit=1000)
    g.load(calibration_file)
    assert g.risk_source == "failure predictor"
    bad = lambda arm, ep: burst(smooth(arm, ep), (ep, arm.step), p=0.4)  # noqa: E731
    rep, _, _ = drive(g, bad, lambda arm, ep, number: smooth(arm, ep), ep=7, steps=96)
    chunk_decisions = [d for d in rep["decisions"] if d["kind"] == "chunk"]
    assert chunk_decisions and all(d["risk_source"] == "failure predictor" + (
        "; rho_before 1: a hard rule fails" if d["received"]["rules"] else "") for d in chunk_decisions)
    accepted = [d for d in chunk_decisions if d["accepted"]]
    kept = [d for d in chunk_decisions if not d["accepted"]]
    assert accepted, "the burst should be repaired somewhere"
    for d in accepted:
        assert d["rho_before"] - d["rho_after"] >= threshold - 1e-6
    for d in kept:  # a flagged chunk left alone: no candidate lowered rho enough
        cands = [c["risk"] for c in d["candidates"]]
        assert not cands or d["rho_before"] - min(cands) < threshold + 1e-4
    assert len(rep["repairs"]) == len(accepted) == sum(rep["interventions_by"].get(k, 0) for k in
                                                        ("plan", "vote", "sample", "project"))
    params = parse_params(RcrmParams, {"risk_threshold": str(threshold)}, owner="rcrm")
    assert type(g).audit(rep, params) == []


def test_audit_catches_a_repair_that_breaks_the_rule():
    params = parse_params(RcrmParams, {"risk_threshold": "0.1", "max_queries_step": "2"}, owner="rcrm")
    good = {"repairs": [[8, 0.9, 0.2, 2], [16, 0.5, 0.4, 0]], "extra_queries": 2}
    from harness.plugins.rcrm import RcrmGuard

    assert RcrmGuard.audit(good, params) == []
    bad = {"repairs": [[8, 0.9, 0.85, 1], [16, 0.9, 0.1, 3]], "extra_queries": 4}
    problems = RcrmGuard.audit(bad, params)
    assert len(problems) == 2 and "step 8" in problems[0] and "max_queries_step 2" in problems[1]
    assert RcrmGuard.audit({}, params)  # no repair log: cannot be audited, and says so


def test_audit_command_on_a_real_run_and_on_a_tampered_record(tmp_path):
    out = tmp_path / "run"
    proc = run_cli("--suite", "spatial", "--tasks", "0", "--init", "0-1", "--stress", "action", "--guard", "on",
                   "--max-steps", "60", "--workers", "1", "--no-progress", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("audit", str(out))
    assert proc.returncode == 0 and proc.stdout.startswith("audit OK:"), proc.stdout + proc.stderr
    lines = (out / "records.jsonl").read_text().splitlines()
    tampered = []
    done = False
    for line in lines:
        rec = json.loads(line)
        reps = (rec.get("guard_report") or {}).get("repairs")
        if reps and not done:
            reps[0][2] = reps[0][1]  # a repair that did not lower rho at all
            done = True
        tampered.append(json.dumps(rec))
    assert done, "the action stress should make the guard repair something in 60 steps"
    (out / "records.jsonl").write_text("\n".join(tampered) + "\n")
    proc = run_cli("audit", str(out))
    assert proc.returncode == 1 and proc.stdout.startswith("audit FAILED: 1 problem(s)"), proc.stdout
    unguarded = tmp_path / "u"
    assert run_cli("--suite", "spatial", "--tasks", "0", "--init", "0", "--max-steps", "8", "--workers", "0",
                   "--no-progress", "--out", str(unguarded)).returncode == 0
    assert run_cli("audit", str(unguarded)).returncode == 2
