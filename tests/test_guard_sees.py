"""What a guard is handed: never the simulator (unless it declares privileged access), and re-queries that cost
what they cost (a stochastic backbone is called again, a deterministic one is not). Real simulator, real plugins."""

from __future__ import annotations

from harness.results.records import read_records
from tests.conftest import run_cli

PROBES = ["--plugin", "tests.probe_plugins"]


def short(out, *extra: str, backbone: str = "scripted") -> list[str]:
    return ["--suite", "spatial", "--tasks", "0", "--episodes", "1", "--max-steps", "16", "--workers", "0",
            "--no-progress", "--backbone", backbone, "--out", str(out), *PROBES, *extra]


def guarded(out):
    (rec,) = [r for r in read_records(out / "records.jsonl") if r.arm == "guarded"]
    return rec


def test_a_guard_cannot_reach_the_simulator_even_when_the_backbone_reads_it(tmp_path):
    proc = run_cli(*short(tmp_path / "a", "--guard", "test-peek"))
    assert proc.returncode == 0, proc.stderr
    rec = guarded(tmp_path / "a")
    assert rec.error is None  # the scripted expert still got its privileged view (it fails without one)
    assert rec.guard_report["looked"] > 16 and rec.guard_report["reached_simulator"] == 0
    assert rec.privileged  # the backbone's own access is still recorded


def test_a_guard_that_declares_privileged_access_gets_it_and_the_probe_can_tell(tmp_path):
    proc = run_cli(*short(tmp_path / "b", "--guard", "test-peek-privileged"))
    assert proc.returncode == 0, proc.stderr
    rec = guarded(tmp_path / "b")
    assert rec.guard_report["reached_simulator"] == rec.guard_report["looked"] > 0
    assert rec.guard_report["privileged"] is True


def test_a_stochastic_backbone_is_called_again_on_a_requery_and_a_deterministic_one_is_not(tmp_path):
    runs = {}
    for backbone in ("test-dice", "test-dice-fixed"):
        out = tmp_path / backbone
        proc = run_cli(*short(out, "--guard", "test-requery", backbone=backbone))
        assert proc.returncode == 0, proc.stderr
        runs[backbone] = {r.arm: r for r in read_records(out / "records.jsonl")}
    dice, fixed = runs["test-dice"], runs["test-dice-fixed"]
    loop_queries = dice["unguarded"].policy_queries  # 16 steps of 4-action chunks
    assert loop_queries == 4 and dice["guarded"].policy_queries == fixed["guarded"].policy_queries == 4
    # stochastic: every re-query ran the backbone (compute paid), none was a re-draw of the loop's chunk
    assert dice["guarded"].backbone_queries == 3 * loop_queries and dice["guarded"].channel_redraws == 0
    # deterministic: re-queries were answered with the loop's chunk (no compute), counted as channel re-draws
    assert fixed["guarded"].backbone_queries == loop_queries and fixed["guarded"].channel_redraws == 2 * loop_queries
    assert dice["unguarded"].channel_redraws == 0 and dice["unguarded"].backbone_queries == loop_queries
    import json

    summary = json.loads((tmp_path / "test-dice-fixed" / "summary.json").read_text())
    cost = summary["conditions"]["none"]["paired"]["cost"]
    assert cost["backbone_queries_per_episode"] == 0 and cost["channel_redraws_per_episode"] == 2 * loop_queries
