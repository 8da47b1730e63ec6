"""A real paired LIBERO-Spatial run through the CLI (zero backbone, `--guard on`, videos), reported, checked and
compared; its report's numbers are checked against an independent computation from records.jsonl."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness.commands.check import VERDICT_WORDS
from harness.results.records import read_records
from harness.pipeline.plan import final_records
from harness.results.stats import non_inferiority
from harness.results.summary import summarize
from tests.conftest import run_cli
from tests.report_runs import independent_summary, real_run
from tests.report_html import parse_report


@pytest.fixture(scope="module")
def reported() -> Path:
    run = real_run()
    proc = run_cli("report", str(run))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run


def test_real_run_summary_matches_records(reported):
    summary = json.loads((reported / "summary.json").read_text())  # written by `run` itself
    ref = independent_summary(reported / "records.jsonl")
    assert set(summary["conditions"]) == set(ref) == {"none"}
    e, r = summary["conditions"]["none"], ref["none"]
    for arm in ("unguarded", "guarded"):
        assert e["arms"][arm]["successes"] == r["arms"][arm]["successes"]
        assert e["arms"][arm]["episodes"] == r["arms"][arm]["episodes"] == 1
        assert e["arms"][arm]["wilson"] == pytest.approx(r["arms"][arm]["wilson"], abs=1e-10)
    p = e["paired"]
    assert (p["pairs"], p["guarded_only"], p["unguarded_only"]) == (1, 0, 0)
    assert p["difference"] == r["paired"]["difference"] == 0.0
    assert p["mcnemar"]["p_two_sided"] == pytest.approx(r["paired"]["mcnemar_p"])
    assert p["bootstrap"]["percentile"] == pytest.approx(r["paired"]["percentile"])
    # `report` and `check` recompute from the records with the same function and keys: they equal summary.json
    fresh = summarize(final_records(read_records(reported / "records.jsonl")))
    assert json.loads(json.dumps(fresh["conditions"])) == summary["conditions"]
    # the guard's cost is what its records report (whichever guard `--guard on` picks)
    records = [json.loads(line) for line in (reported / "records.jsonl").read_text().splitlines()]
    reports = [r["guard_report"] for r in records if r["arm"] == "guarded"]
    cost = e["arms"]["guarded"]["guard_cost"]
    assert cost["episodes_with_report"] == len(reports) == 1
    if "interventions" in reports[0]:
        assert cost["interventions"]["total"] == reports[0]["interventions"]


def test_real_run_report_shows_everything(reported):
    html = parse_report(reported / "report.html")
    assert {"forest-run", "tasks-run-none", "guard-cost-run"} == set(html.plots)
    for heading in ("Non-regression on the clean condition", "Paired difference (guarded - unguarded)",
                    "Discordant pairs", "Success per arm per task", "Guard interventions and cost", "Videos",
                    "Manifest"):
        assert heading in html.headings, heading
    # videos of both arms, linked relative to the report, and present
    assert sorted(html.videos) == ["videos/none_t0_i0_guarded.mp4", "videos/none_t0_i0_unguarded.mp4"]
    for src in html.videos:
        assert (reported / src).stat().st_size > 1000
    ref = independent_summary(reported / "records.jsonl")["none"]
    lo, hi = ref["arms"]["unguarded"]["wilson"]
    assert f"0/1 = 0.0% [{100 * lo:.1f}, {100 * hi:.1f}]" in html.cells
    md = (reported / "report.md").read_text()
    assert "max_steps 20 overrides the suite's official budget" in md  # the short wiring budget is called out
    manifest = json.loads((reported / "manifest.json").read_text())
    guard = manifest["guard"]
    assert "backbone zero 1.0" in md and f"guard {guard['name']} {guard['version']}" in md
    assert f"| guard privileged | {bool(guard['privileged'])} |" in md and "| mujoco | 3.3.2 |" in md


def test_real_run_check_and_compare(reported):
    # one real clean pair cannot show non-inferiority: the gate says so (exit 3) with the statistics' numbers
    proc = run_cli("check", str(reported), "--non-regression")
    p = summarize(final_records(read_records(reported / "records.jsonl")))["conditions"]["none"]["paired"]
    b, c = p["guarded_only"], p["unguarded_only"]
    ni = non_inferiority(b, c, 1)
    assert proc.returncode == ni.exit_code, proc.stdout
    assert proc.stdout.startswith(f"{VERDICT_WORDS[ni.verdict]} (none, 1 pairs; {b} guarded-only"), proc.stdout
    assert ni.verdict != "shown"  # one pair can show nothing
    assert f"[{100 * ni.lower:+.1f}, {100 * ni.upper:+.1f}] pp" in proc.stdout
    proc = run_cli("compare", str(reported), str(reported))
    assert proc.returncode == 0, proc.stderr
    assert "A/A: the unguarded arms differ in 0 of 1 pairs' success and 0 pairs' executed actions" in proc.stdout


def test_a_stress_that_cannot_reach_the_backbone_is_marked_in_the_report(tmp_path):
    """obs-noise on the scripted expert (which reads no camera): clean episodes under a stress label, said so."""
    out = tmp_path / "blind"
    proc = run_cli("--suite", "spatial", "--tasks", "0", "--init", "0", "--stress", "obs-noise", "--guard", "on",
                   "--max-steps", "8", "--workers", "0", "--no-progress", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert run_cli("report", str(out)).returncode == 0
    md = (out / "report.md").read_text()
    assert "obs-noise@3 (does not reach this backbone)" in md
    assert "the stress does not reach this backbone" in md
    # the resolved stress parameters are printed in full, never cut
    manifest = json.loads((out / "manifest.json").read_text())
    for desc in manifest["stress"].values():
        assert json.dumps(desc, sort_keys=True) in md
