"""`rcrm-harness audit` recomputes every repair from what the record holds: a real guarded run audits clean, and an
edit of any field the audit relies on, one at a time, fails it (exit 1) naming the step and the field. Model files
declare their role and inputs: a model in the wrong slot, or of the wrong input width, is a usage error before
anything is written."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.audit import pack, unpack
from harness.plugins.rcrm.mlp import fit_mlp
from harness.plugins.rcrm.params import RcrmParams
from harness.interfaces.params import parse_params
from harness.infra.rng import keyed_generator
from tests.conftest import run_cli

RUN = ("--suite", "spatial", "--tasks", "0", "--init", "0-1", "--stress", "action-noise", "--severity", "3",
       "--guard", "on", "--max-steps", "60", "--workers", "1", "--no-progress")


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("audit") / "run"
    proc = run_cli(*RUN, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def _records(run: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (run / "records.jsonl").read_text().splitlines() if x.strip()]


def _first_repaired(records: list[dict[str, Any]]) -> dict[str, Any]:
    return next(r for r in records if r["arm"] == "guarded" and r["guard_report"]["repairs"])


def _received(report: dict[str, Any], step: int) -> tuple[np.ndarray, slice]:
    """All received rows of the evidence, and the rows of the query at `step`."""
    ev = report["evidence"]
    rows = unpack(ev["received"], 7).copy()
    start = 0
    for q in ev["queries"]:
        if q[0] == step:
            return rows, slice(start, start + q[1])
        start += q[1]
    raise AssertionError(f"no query at step {step}")


def _repaired_step(report: dict[str, Any]) -> int:
    return report["evidence"]["returned"][0][0]


# -- the edits: each changes one field the audit relies on, and says what the audit must name -------------------------

def edit_executed_action(rep: dict[str, Any]) -> str:
    """An executed action of a repaired chunk put back to the received one."""
    ev = rep["evidence"]
    step = _repaired_step(rep)
    returned = unpack(ev["returned"][0][1], 7).copy()
    rows, own = _received(rep, step)
    i = int(np.flatnonzero(~np.all(returned == rows[own], axis=1))[0])
    returned[i] = rows[own][i]
    ev["returned"][0][1] = pack(returned)
    return f"step {step}: evidence: the"


def edit_received_action(rep: dict[str, Any]) -> str:
    """The received action the repair changed, replaced by its repair (as if the channel had delivered it)."""
    ev = rep["evidence"]
    step = _repaired_step(rep)
    returned = unpack(ev["returned"][0][1], 7)
    rows, own = _received(rep, step)
    block = rows[own]
    changed = np.flatnonzero(~np.all(returned == block, axis=1))
    block[changed] = returned[changed]
    rows[own] = block
    ev["received"] = pack(rows)
    return f"step {step}: "


def edit_rho_before(rep: dict[str, Any]) -> str:
    entry = rep["repairs"][0]
    entry[1] = round(entry[1] + 0.05, 6) if entry[1] <= 0.95 else round(entry[1] - 0.05, 6)
    return f"step {entry[0]}: repairs: rho before"


def edit_rho_after(rep: dict[str, Any]) -> str:
    """Still within the rule (a lower risk after): only the recomputation can see it."""
    entry = rep["repairs"][0]
    entry[2] = round(max(0.0, entry[2] - 0.01), 6) if entry[2] >= 0.01 else round(entry[2] + 0.01, 6)
    return f"step {entry[0]}: repairs: rho after"


def edit_decision_rho(rep: dict[str, Any]) -> str:
    d = next(d for d in rep["decisions"] if d["kind"] == "chunk" and d["accepted"])
    d["rho_before"] = round(d["rho_before"] - 0.01, 6)
    return f"step {d['step']}: decision rho_before"


def edit_calibration_digest(rep: dict[str, Any]) -> str:
    rep["calibration"] = "0" * 16
    return "calibration: digest '0000000000000000' in the record"


def edit_model_digest(rep: dict[str, Any]) -> str:
    rep["models"] = {"neural": "f" * 64}
    return "models.neural: sha256"


def edit_repair_count(rep: dict[str, Any]) -> str:
    kind = next(iter(rep["interventions_by"]))
    rep["interventions_by"][kind] += 1
    rep["interventions"] += 1
    return "interventions_by (chunk repairs):"


def drop_repair(rep: dict[str, Any]) -> str:
    entry = rep["repairs"].pop(0)
    return f"step {entry[0]}: the executed chunk differs from the received one, and no repair is logged"


def edit_extra_queries(rep: dict[str, Any]) -> str:
    rep["extra_queries"] -= 1
    return "extra_queries:"


EDITS: dict[str, Callable[[dict[str, Any]], str]] = {f.__name__: f for f in (
    edit_executed_action, edit_received_action, edit_rho_before, edit_rho_after, edit_decision_rho,
    edit_calibration_digest, edit_model_digest, edit_repair_count, drop_repair, edit_extra_queries)}


def _edited_copy(run: Path, dest: Path, edit: Callable[[dict[str, Any]], str]) -> str:
    shutil.copytree(run, dest)
    records = _records(run)
    target = _first_repaired(records)
    expected = edit(target["guard_report"])
    (dest / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return expected


def test_the_unedited_run_audits_clean_and_its_guard_repaired(run):
    records = _records(run)
    guarded = [r for r in records if r["arm"] == "guarded"]
    repairs = sum(len(r["guard_report"]["repairs"]) for r in guarded)
    assert repairs > 0, "action-noise at severity 3 should make the guard repair within 60 steps"
    proc = run_cli("audit", str(run))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith(f"audit OK: {repairs} repairs in {len(guarded)} guarded episodes")
    assert f"risks recomputed from the evidence of {len(guarded)} episodes" in proc.stdout


@pytest.mark.parametrize("name", sorted(EDITS))
def test_an_edited_field_fails_the_audit_naming_it(run, tmp_path, name):
    expected = _edited_copy(run, tmp_path / "run", EDITS[name])
    proc = run_cli("audit", str(tmp_path / "run"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert proc.stdout.startswith("audit FAILED:") and expected in proc.stdout, (expected, proc.stdout)


def test_a_record_without_evidence_cannot_pass(run, tmp_path):
    _edited_copy(run, tmp_path / "run", lambda rep: str(rep.pop("evidence")))
    proc = run_cli("audit", str(tmp_path / "run"))
    assert proc.returncode == 1 and "evidence: the record holds none" in proc.stdout, proc.stdout


def test_the_manifest_names_the_calibration_by_digest(run):
    manifest = json.loads((run / "manifest.json").read_text())
    files = manifest["guard"]["files"]
    path = Path(manifest["config"]["calibration"])
    assert files["calibration"]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    digests = {r["guard_report"]["calibration"] for r in _records(run) if r["arm"] == "guarded"}
    assert digests == {files["calibration"]["digest"]}


# -- model files: role and inputs ------------------------------------------------------------------------------------

def _value_model(path: Path) -> Path:
    states = keyed_generator("audit-value").normal(size=(200, 8))
    fit_mlp(states, states[:, 0], keyed_generator("audit-value-mlp"), output="linear", inputs="next_state",
            epochs=20).save(path)
    return path


def _narrow_predictor(path: Path) -> Path:
    x = keyed_generator("audit-narrow").normal(size=(200, 30))
    fit_mlp(x, (x[:, 0] > 0).astype(float), keyed_generator("audit-narrow-mlp"), epochs=20).save(path)
    return path


def _refused(tmp_path: Path, opt: str) -> str:
    out = tmp_path / "never"
    proc = run_cli(*RUN, "--guard-opt", opt, "--out", str(out))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert not out.exists(), "refused before anything is written"
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_a_value_model_given_as_the_failure_predictor_is_refused(tmp_path):
    path = _value_model(tmp_path / "value.npz")
    line = _refused(tmp_path, f"neural={path}")
    assert "'value' model, not a 'failure-predictor' one" in line and f"--guard-opt value={path}" in line, line


def test_a_model_of_the_wrong_input_width_is_refused(tmp_path):
    path = _narrow_predictor(tmp_path / "narrow.npz")
    line = _refused(tmp_path, f"neural={path}")
    assert "takes 30 inputs, the reward center feeds 34" in line and "rcrm-harness rest" in line, line


def test_a_model_file_that_declares_nothing_is_refused_with_how_to_recreate_it(tmp_path):
    model = fit_mlp(np.zeros((4, 8)), np.zeros(4), keyed_generator("old"), output="linear", inputs="next_state",
                    epochs=1)
    arrays = {"output": np.array("linear"), "inputs": np.array("next_state")}
    for i, (w, b) in enumerate(model.weights):
        arrays[f"W{i}"], arrays[f"b{i}"] = w, b
    path = tmp_path / "old.npz"
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)  # the format before models declared role and inputs
    line = _refused(tmp_path, f"value={path}")
    assert "declares no role or input names" in line and "re-create it with `rcrm-harness rest`" in line, line


def test_input_files_carry_each_model_digest(tmp_path):
    path = _value_model(tmp_path / "value.npz")
    params = parse_params(RcrmParams, {"value": str(path)}, owner="rcrm")
    files = RcrmGuard.input_files(params, None)
    assert files == {"value": {"spec": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                               "role": "value", "inputs": "next_state", "input_dim": 8}}
