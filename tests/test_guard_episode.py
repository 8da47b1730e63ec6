"""RCRM-Guard in real LIBERO episodes, through the real CLI: a corrupted gripper command repaired (and why), the
calibrate command, and clean non-interference (identical actions wherever no intervention fired)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli

PLUGIN = ("--plugin", "tests.guard_plugins")
SHORT = ("--suite", "spatial", "--tasks", "0", "--backbone", "guardtest-reach", "--workers", "1", "--no-progress")


def records(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "records.jsonl").read_text().splitlines()]


def executed(run_dir: Path, rec: dict) -> np.ndarray:
    with np.load(run_dir / rec["trajectory"]) as z:
        return np.array(z["executed"])


def test_a_corrupted_gripper_command_is_repaired_and_the_record_says_why(tmp_path):
    out = tmp_path / "blip"
    r = run_cli("run", *SHORT, *PLUGIN, "--init", "0", "--max-steps", "40", "--stress", "guardtest-blip",
                "--guard", "on", "--save-trajectories", "--out", str(out))
    assert r.returncode == 0, r.stderr
    recs = {x["arm"]: x for x in records(out)}
    assert recs["guarded"]["guard"] == "rcrm:full"
    unguarded, guarded = executed(out, recs["unguarded"]), executed(out, recs["guarded"])
    # The stressor inverted the gripper of actions 2 and 3 of the chunk queried at step 16 (open -> close).
    assert unguarded[18, 6] == 1.0 and unguarded[19, 6] == 1.0
    assert (guarded[:40, 6] == -1.0).all(), "the guard restored the open gripper"
    np.testing.assert_array_equal(unguarded[:18], guarded[:18])
    rep = recs["guarded"]["guard_report"]
    assert rep["interventions"] == 1 and rep["intervention_steps"] == [16] and rep["extra_queries"] == 0
    assert rep["calibrated"] is False  # out of the box: the rule channel alone
    (d,) = rep["decisions"]
    assert d["step"] == 16 and d["accepted"] and d["chosen"] == "project"
    assert d["received"]["rules"] == {"reversal": [2, 3]} and d["received"]["risk"] == 1.0
    assert [c["i"] for c in d["changed"]] == [2, 3]
    assert all(c["before"][6] == 1.0 and c["after"][6] == -1.0 for c in d["changed"])
    assert "project" in d["why"] and "risk 1.000 -> 0.000" in d["why"]
    w = d["received"]["worst"]
    assert w["key"] == "t0|open|*" and w["centered"] == w["raw"] - w["mean_before"]


@pytest.fixture(scope="module")
def calibration(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cal") / "calibration.json"
    r = run_cli("calibrate", *SHORT, *PLUGIN, "--init", "40-42", "--max-steps", "96", "--out", str(path))
    assert r.returncode == 0, r.stderr
    return path


def test_calibrate_writes_a_file_from_clean_episodes(calibration):
    doc = json.loads(calibration.read_text())
    assert doc["type"] == "rcrm-calibration" and doc["backbone"] == "guardtest-reach"
    assert doc["inits"] == [40, 41, 42] and doc["stats"]["episodes"] == 3
    assert all(len(e["chunks"]) == 12 for e in doc["episodes"])  # 96 steps / 8
    run = records(Path(doc["run_dir"]))
    assert {r["guard"] for r in run if r["arm"] == "guarded"} == {"rcrm:record"}
    assert {r["stress_id"] for r in run} == {"none"}
    r = run_cli("calibrate", *SHORT, *PLUGIN, "--out", str(calibration))
    assert r.returncode == 2 and "exists" in r.stderr


def test_guarded_clean_episodes_match_unguarded_wherever_no_intervention_fired(tmp_path, calibration):
    out = tmp_path / "clean"
    r = run_cli("run", *SHORT, *PLUGIN, "--init", "0-2", "--max-steps", "96", "--guard", "on",
                "--calibration", str(calibration), "--save-trajectories", "--out", str(out))
    assert r.returncode == 0, r.stderr
    recs = records(out)
    pairs: dict[str, dict] = {}
    for x in recs:
        pairs.setdefault(x["pair_key"], {})[x["arm"]] = x
    assert len(pairs) == 3
    untouched = 0
    for pair in pairs.values():
        g, u = pair["guarded"], pair["unguarded"]
        rep = g["guard_report"]
        assert rep["calibrated"] is True and rep["channels"] == ["rule", "heuristic"]
        first = min(rep["intervention_steps"], default=None)
        a, b = executed(out, u), executed(out, g)
        upto = len(a) if first is None else first
        np.testing.assert_array_equal(a[:upto], b[:upto])
        if first is None:
            untouched += 1
            assert g["actions_digest"] == u["actions_digest"] and g["success"] == u["success"]
        assert rep["flagged"] <= 0.25 * rep["reviewed"]
    assert untouched >= 2


def test_guard_on_for_the_default_backbone_uses_the_shipped_calibration(tmp_path):
    """`--guard on` on scripted/spatial without --calibration runs the calibrated guard; `--calibration none`
    the rule-only one; the file is one `rcrm-harness calibrate` wrote (its digest is recorded)."""
    from harness.plugins.rcrm.calibration import read
    from harness.plugins.rcrm.shipped import SHIPPED_DIR

    shipped = SHIPPED_DIR / "scripted-libero_spatial.json.gz"
    data = read(shipped)
    assert data["backbone"] == "scripted" and data["suite"] == "libero_spatial" and data["backbone_opts"] == {}
    # fresh placements only: no official init state is a calibration episode
    assert data["init_source"] == "fresh" and data["init_seed"] == 0 and set(data["inits"]) == set(range(10))
    assert data["command"][1:3] == ["calibrate", "--suite"] and "fresh:10" in data["command"]
    base = ("run", "--suite", "spatial", "--tasks", "0", "--init", "0", "--max-steps", "16", "--guard", "on",
            "--workers", "0", "--no-progress")
    reports = {}
    for name, extra in (("shipped", ()), ("none", ("--calibration", "none"))):
        r = run_cli(*base, *extra, "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr
        (guarded,) = [x for x in records(tmp_path / name) if x["arm"] == "guarded"]
        reports[name] = guarded["guard_report"]
        assert "RCRM-Guard calibration: " + ("shipped" if name == "shipped" else "none") in r.stderr
    assert reports["shipped"]["calibrated"] is True and reports["shipped"]["calibration"] == data["digest"]
    assert reports["none"]["calibrated"] is False


def test_the_shipped_calibration_is_only_for_default_backbone_options():
    import argparse

    from harness.commands import run as run_command

    parser = argparse.ArgumentParser()
    run_command.add_parser(parser.add_subparsers())

    def calibration(*argv: str) -> str | None:
        config, _ = run_command.config_from_args(parser.parse_args(["run", "--suite", "spatial", *argv]))
        return config.calibration

    assert calibration("--guard", "on").endswith("scripted-libero_spatial.json.gz")
    assert calibration("--guard", "on", "--backbone-opt", "chunk_size=4") is None
    assert calibration("--guard", "on", "--guard-opt", "variant=record") is None
    assert calibration("--guard", "identity") is None and calibration("--guard", "off") is None
    assert calibration("--guard", "on", "--backbone", "zero") is None
