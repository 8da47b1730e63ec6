"""A stress condition serialises itself: the manifest holds it, resume and the summary read it back, no id is parsed."""

from __future__ import annotations

import json

import pytest

from harness.pipeline.config import StressCondition
from harness.results.records import read_records
from harness.api.session import load_resume_config
from tests.conftest import run_cli

SWEPT = StressCondition((("action-noise", 2, (("std", "0.2"),)), ("gripper-flip", 2, ())))


def test_a_condition_round_trips_through_its_json_form():
    for condition in (StressCondition(), StressCondition((("action-noise", 3, ()),)), SWEPT):
        again = StressCondition.from_dict(json.loads(json.dumps(condition.to_dict())))
        assert again == condition and again.stress_id == condition.stress_id
    # the id keeps its old spelling; the label drops the severities and keeps the overrides' hash
    suffix = SWEPT.stress_id.partition("#")[2]
    assert SWEPT.stress_id == f"action-noise@2+gripper-flip@2#{suffix}" and len(suffix) == 6
    assert SWEPT.describe() == {"label": f"action-noise+gripper-flip#{suffix}", "severity": 2,
                                "parts": [["action-noise", 2], ["gripper-flip", 2]]}
    mixed = StressCondition((("action-noise", 1, ()), ("gripper-flip", 4, ())))
    assert mixed.severity is None and mixed.slug == "action-noise1_gripper-flip4"
    assert StressCondition().describe() == {"label": "none", "severity": None, "parts": []}


def test_an_entry_whose_id_does_not_match_its_stressors_is_refused():
    edited = SWEPT.to_dict()
    edited["stressors"][0]["severity"] = 3
    with pytest.raises(ValueError, match="lists stressors that make"):
        StressCondition.from_dict(edited)


def test_old_manifests_with_conditions_full_are_read():
    old = {"conditions": [SWEPT.stress_id, "none"],
           "conditions_full": [[["action-noise", 2, [["std", "0.2"]]], ["gripper-flip", 2, []]], []]}
    assert StressCondition.all_from_config(old) == (SWEPT, StressCondition())


def _records(out):
    return sorted(json.dumps(r.comparable(), sort_keys=True) for r in read_records(out / "records.jsonl"))


def _drop_last_record(out) -> None:
    path = out / "records.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-1]))


def test_the_manifest_holds_the_conditions_and_old_run_directories_resume(tmp_path):
    out = tmp_path / "run"
    args = ["run", "--suite", "spatial", "--backbone", "zero", "--tasks", "0", "--episodes", "1", "--max-steps", "4",
            "--stress", "action-noise", "--severity", "1-2", "--stress-opt", "action-noise.std=0.2",
            "--workers", "0", "--no-progress"]
    first = run_cli(*args, "--out", str(out))
    assert first.returncode == 0, first.stderr
    whole = _records(out)
    summary = json.loads((out / "summary.json").read_text())
    manifest = json.loads((out / "manifest.json").read_text())
    declared = StressCondition.all_from_config(manifest["config"])
    assert "conditions_full" not in manifest["config"]
    assert [c.stress_id for c in declared] == list(summary["conditions"]) and len(declared) == 2
    (label,) = summary["sweeps"]  # the two severities form one sweep, read from the conditions themselves
    assert label.startswith("action-noise#") and [p["severity"] for p in summary["sweeps"][label]] == [1, 2]

    # `run --resume DIR` alone rebuilds the config from the manifest: the same conditions, so the same plan
    config, _ = load_resume_config(out)
    assert config.conditions == declared and config.conditions[0].stressors[0][2] == (("std", "0.2"),)

    # a run directory written before conditions serialised themselves resumes too, to the same records and summary
    manifest["config"]["conditions_full"] = [[list(s) for s in c.stressors] for c in declared]
    manifest["config"]["conditions"] = [c.stress_id for c in declared]
    (out / "manifest.json").write_text(json.dumps(manifest))
    _drop_last_record(out)
    old = run_cli("run", "--resume", str(out), "--no-progress")
    assert old.returncode == 0, old.stderr
    assert "(1 already done)" in old.stderr and _records(out) == whole
    again = json.loads((out / "summary.json").read_text())
    assert again["sweeps"] == summary["sweeps"]
    assert [e["stress"] for e in again["conditions"].values()] == [e["stress"] for e in summary["conditions"].values()]
