"""What extensions declare, checked: reachability (a stressor that changes nothing the backbone reads is said before
episode one, marked in records and summary, and shown by `list`; undeclared plugins are "unknown", never "does not
reach"), and a backbone's declared chunk size."""

from __future__ import annotations

import json

import pytest

from harness.errors import UsageError
from harness.interfaces.reach import DOES_NOT_REACH, REACHES, UNKNOWN, backbone_reads, combine, reach
from harness.interfaces.registry import build_registry, check_extension
from harness.interfaces.stressor import ObservationStressor, severity_table
from tests.conftest import run_cli

PLUGIN = ("--plugin", "tests.declared_plugins")
SHORT = ("--suite", "spatial", "--tasks", "0", "--episodes", "1", "--max-steps", "5", "--workers", "1", "--no-progress")


def test_a_camera_stressor_on_a_blind_backbone_is_said_before_episode_one(tmp_path):
    out = tmp_path / "run"
    proc = run_cli(*SHORT, "--backbone", "zero", "--stress", "obs-noise", "--guard", "on", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    warning = [i for i, line in enumerate(lines) if line.startswith("warning: stress condition obs-noise@3")]
    result = [i for i, line in enumerate(lines) if line.startswith("stress obs-noise@3")]
    assert len(warning) == 1 and len(result) == 1 and warning[0] < result[0], proc.stderr
    assert "does not reach backbone zero" in lines[warning[0]] and "zero reads nothing" in lines[warning[0]]
    assert "(does not reach this backbone)" in lines[result[0]]
    # the run's last line speaks percentage points, like check, compare and the report
    assert lines[result[0]].endswith("paired difference (guarded - unguarded) +0.0 pp")
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert len(records) == 2 and all(r["stress"][0]["reach"] == DOES_NOT_REACH for r in records)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["conditions"]["obs-noise@3"]["reach"] == {"status": DOES_NOT_REACH,
                                                              "stressors": {"obs-noise": DOES_NOT_REACH}}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["reach"]["obs-noise@3"]["backbone_reads"] == []


def test_the_camera_a_stressor_corrupts_decides_whether_it_reaches(tmp_path):
    """A backbone that reads only the wrist camera: agentview noise does not reach it, noise on both cameras does."""
    out = tmp_path / "run"
    proc = run_cli(*SHORT, *PLUGIN, "--backbone", "wrist-only", "--stress", "obs-noise", "--severity", "3",
                   "--stress-opt", "obs-noise.camera=both", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "warning:" not in proc.stderr
    record = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert record["stress"][0]["reach"] == REACHES and record["stress"][0]["events"]["robot0_eye_in_hand"] > 0
    agentview = run_cli(*SHORT, *PLUGIN, "--backbone", "wrist-only", "--stress", "obs-noise,sim-camera",
                        "--out", str(tmp_path / "agentview"))
    assert agentview.returncode == 0, agentview.stderr
    assert "warning: stress condition obs-noise@3+sim-camera@3 does not reach backbone wrist-only" in agentview.stderr
    assert "obs-noise changes camera:agentview; sim-camera changes camera:agentview" in agentview.stderr


def test_list_shows_reachability_for_the_chosen_backbone():
    scripted = run_cli("list")
    assert scripted.returncode == 0, scripted.stderr
    rows = {line.split()[0]: line for line in scripted.stdout.splitlines() if line.startswith("  ")}
    for name in ("obs-noise", "visual-patch", "proprio-noise", "lang-suffix", "sim-camera", "sim-light"):
        assert rows[name].endswith("does not reach scripted]"), rows[name]
    for name in ("action", "action-noise", "sim-objects", "sim-joints"):
        assert rows[name].endswith("; reaches scripted]"), rows[name]
    assert "[reads sim]" in rows["scripted"]
    # a guard privileged only with some parameters says which; one that never is says nothing
    assert rows["sample"].endswith("[privileged with selector=expert, selector=rollout, label=expert or label=rollout]"), rows["sample"]
    assert "privileged" not in rows["identity"]
    wrist = run_cli("list", *PLUGIN, "--backbone", "wrist-only")
    rows = {line.split()[0]: line for line in wrist.stdout.splitlines() if line.startswith("  ")}
    assert rows["sim-light"].endswith("reaches wrist-only]") and rows["obs-noise"].endswith("does not reach wrist-only]")
    # a plugin that declares nothing is "may or may not", on either side
    assert rows["shade"].endswith("may or may not reach wrist-only]")
    undeclared = run_cli("list", *PLUGIN, "--backbone", "undeclared")
    rows = {line.split()[0]: line for line in undeclared.stdout.splitlines() if line.startswith("  ")}
    assert rows["obs-noise"].endswith("may or may not reach undeclared]")
    assert rows["action-noise"].endswith("reaches undeclared]")  # the executed actions change whatever it reads


def test_undeclared_means_unknown_and_a_condition_reaches_when_one_stressor_does():
    camera = frozenset({"camera:agentview"})
    assert reach(None, frozenset()) == UNKNOWN and reach(camera, None) == UNKNOWN
    assert reach(frozenset({"action"}), None) == REACHES and reach(frozenset({"sim"}), frozenset()) == REACHES
    assert reach(camera, frozenset({"camera"})) == REACHES and reach(frozenset({"camera"}), camera) == REACHES
    assert reach(camera, frozenset({"camera:robot0_eye_in_hand", "proprio"})) == DOES_NOT_REACH
    assert combine([DOES_NOT_REACH, REACHES]) == REACHES and combine([DOES_NOT_REACH, UNKNOWN]) == UNKNOWN
    assert combine([DOES_NOT_REACH, DOES_NOT_REACH]) == DOES_NOT_REACH


def test_a_malformed_declaration_is_refused():
    class Pixels(ObservationStressor):
        name = "pixels"
        version = "1.0"
        touches = frozenset({"pixels"})
        severities = severity_table()

        def observation(self, obs, rng, query):
            return obs

    with pytest.raises(TypeError, match="unknown input 'pixels'"):
        check_extension("stressor", Pixels)
    backbone = build_registry(("tests.declared_plugins",)).get("backbone", "wrist-only").cls

    class Eyes(backbone):
        @classmethod
        def reads(cls, params):
            return "camera"

    with pytest.raises(UsageError, match="not the string 'camera'"):
        backbone_reads(Eyes, None)


def test_a_chunk_longer_than_the_declared_chunk_size_is_an_error_record(tmp_path):
    out = tmp_path / "run"
    proc = run_cli(*SHORT, *PLUGIN, "--backbone", "overlong", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    record = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert record["error"]["type"] == "BadChunk" and record["steps"] == 0
    assert record["error"]["message"] == "overlong returned 4 actions; it declares chunk_size 2"
