"""summary.json statistics, `report`, `check` and `compare` on constructed run directories (records written as
files), plus a headless-Chromium screenshot of a rendered report."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harness.cli import main as cli_main
from harness.results.records import read_records, write_records_atomic
from harness.report.data import load_run
from harness.pipeline.plan import final_records
from harness.results.summary import summarize
from tests.conftest import run_cli
from tests.report_html import parse_report
from tests.report_runs import (
    chromium,
    conditions_of,
    episode,
    independent_summary,
    manifest,
    paired_records,
    sweep_stress,
    write_run,
)

TASKS = range(4)
INITS = range(25)
SEVERITIES = (1, 2, 3)


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory) -> Path:
    """A paired run with a clean condition and a three-level severity sweep, guard rescuing more as stress grows."""
    rng = np.random.default_rng(2026)
    recs = paired_records(rng, tasks=TASKS, inits=INITS, p_unguarded=lambda t: 0.5 + 0.1 * t, rescue=0.05, harm=0.02,
                          run_id="sweep")
    for s in SEVERITIES:
        recs += paired_records(rng, tasks=TASKS, inits=INITS, p_unguarded=lambda t, s=s: max(0.05, 0.8 - 0.2 * s),
                               rescue=0.15 * s, harm=0.05, stress_id=f"action_noise@{s}", run_id="sweep")
    m = manifest("sweep", tasks=TASKS, inits=INITS, stress=sweep_stress("action_noise", SEVERITIES))
    return write_run(tmp_path_factory.mktemp("sweep") / "sweep", recs, m)


def _clean_run(directory: Path, *, harm: float, rescue: float, seed_rng: int, guard: str = "identity",
               inits=range(50)) -> Path:
    rng = np.random.default_rng(seed_rng)
    recs = paired_records(rng, tasks=range(5), inits=inits, p_unguarded=lambda t: 0.7, rescue=rescue, harm=harm,
                          run_id=directory.name, guard=guard)
    return write_run(directory, recs, manifest(directory.name, tasks=range(5), inits=inits))


# -- summary.json -------------------------------------------------------------------------------------------------


def test_summary_keeps_old_keys_and_adds_statistics(sweep_run):
    declared = conditions_of(sweep_stress("action_noise", SEVERITIES))
    s = summarize(final_records(read_records(sweep_run / "records.jsonl")), stress_conditions=declared)
    entry = s["conditions"]["none"]
    for arm in ("unguarded", "guarded"):
        assert {"successes", "episodes", "errors", "per_task", "wilson", "success_rate"} <= set(entry["arms"][arm])
        assert set(entry["arms"][arm]["per_task"]) == {"0", "1", "2", "3"}
    p = entry["paired"]
    assert {"pairs", "both_succeed", "guarded_only", "unguarded_only", "neither", "difference", "unpaired"} <= set(p)
    assert p["pairs"] == 100 and p["unpaired"] == []
    assert p["bootstrap"]["n_resamples"] == 10000 and p["bootstrap"]["method"] == "bootstrap"
    lo, hi = p["bootstrap"]["bca"]
    assert lo <= p["difference"] <= hi
    assert set(p["mcnemar"]) >= {"p_two_sided", "p_guarded_better", "p_guarded_worse", "p_holm"}
    # Holm over the four conditions: each adjusted p is at least its raw p and the family is listed
    assert s["stats"]["holm_family"] == ["none"] + [f"action_noise@{k}" for k in SEVERITIES]
    for e in s["conditions"].values():
        assert e["paired"]["mcnemar"]["p_holm"] >= e["paired"]["mcnemar"]["p_two_sided"]
    assert [x["severity"] for x in s["sweeps"]["action_noise"]] == list(SEVERITIES)
    assert s["conditions"]["action_noise@2"]["stress"] == {"label": "action_noise", "severity": 2,
                                                           "parts": [["action_noise", 2]]}
    cost = entry["arms"]["guarded"]["guard_cost"]
    assert cost["interventions"]["reported"] == 100
    # the summary is a pure function of the records: computing it twice gives the same JSON
    again = summarize(final_records(read_records(sweep_run / "records.jsonl")), stress_conditions=declared)
    assert json.dumps(again, sort_keys=True) == json.dumps(s, sort_keys=True)
    # ... and `report`/`check` read the same conditions from the manifest
    assert json.dumps(load_run(sweep_run).summary, sort_keys=True) == json.dumps(s, sort_keys=True)
    # an id the run never declared is described by its id alone and joins no sweep (no parsing of ids)
    undeclared = summarize(final_records(read_records(sweep_run / "records.jsonl")))
    assert undeclared["conditions"]["action_noise@2"]["stress"] == {"label": "action_noise@2", "severity": None,
                                                                    "parts": []}
    assert undeclared["sweeps"] == {}


def test_summary_matches_an_independent_computation(sweep_run):
    s = summarize(final_records(read_records(sweep_run / "records.jsonl")))
    ref = independent_summary(sweep_run / "records.jsonl")
    assert set(s["conditions"]) == set(ref)
    for sid, r in ref.items():
        e = s["conditions"][sid]
        for arm, ra in r["arms"].items():
            assert e["arms"][arm]["successes"] == ra["successes"] and e["arms"][arm]["episodes"] == ra["episodes"]
            assert e["arms"][arm]["wilson"] == pytest.approx(ra["wilson"], abs=1e-10)
            for t, rt in ra["per_task"].items():
                assert e["arms"][arm]["per_task"][t]["successes"] == rt["successes"]
                assert e["arms"][arm]["per_task"][t]["wilson"] == pytest.approx(rt["wilson"], abs=1e-10)
        p, rp = e["paired"], r["paired"]
        for key in ("pairs", "both_succeed", "guarded_only", "unguarded_only"):
            assert p[key] == rp[key], key
        assert p["difference"] == pytest.approx(rp["difference"])
        assert p["mcnemar"]["p_two_sided"] == pytest.approx(rp["mcnemar_p"], rel=1e-9)
        # separate random streams: percentile endpoints agree to Monte Carlo error (pairs of 100: steps of 0.01)
        assert p["bootstrap"]["percentile"] == pytest.approx(rp["percentile"], abs=0.011)


def test_a_missing_partner_is_an_error(tmp_path, capsys):
    recs = [episode(0, i, arm, True) for i in range(4) for arm in ("unguarded", "guarded")][:-1]
    run = write_run(tmp_path / "torn", recs, manifest("torn", tasks=[0], inits=range(4)))
    p = summarize(recs)["conditions"]["none"]["paired"]
    assert p["unpaired"] == ["libero_spatial|t0|i3|s0|none"] and "no partner" in p["error"]
    assert p["difference"] is None and "bootstrap" not in p
    assert cli_main(["check", str(run), "--non-regression"]) == 2
    assert "no partner" in capsys.readouterr().err


# -- check --------------------------------------------------------------------------------------------------------


def test_check_loads_runs_without_matplotlib(tmp_path):
    """`check`, `compare` and `audit` read runs through `harness.report` and draw nothing: matplotlib (about 1.5 s to
    import) waits for the first figure."""
    import subprocess
    import sys

    recs = [episode(0, i, arm, True) for i in range(4) for arm in ("unguarded", "guarded")]
    run = write_run(tmp_path / "run", recs, manifest("run", tasks=[0], inits=range(4)))
    code = ("import sys; from harness.cli import main; rc = main(['check', sys.argv[1], '--non-regression']); "
            "print(rc, 'matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(run)], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "False", out.stdout + out.stderr


def test_check_has_three_verdicts_with_their_exit_codes(tmp_path, capsys):
    bad = _clean_run(tmp_path / "bad", harm=0.2, rescue=0.0, seed_rng=1)
    good = _clean_run(tmp_path / "good", harm=0.0, rescue=0.02, seed_rng=2)
    proc = run_cli("check", str(bad), "--non-regression", "--margin", "0.02")
    assert proc.returncode == 1, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("REGRESSION (none, 250 pairs") and "Tango score interval [" in lines[0]
    assert cli_main(["check", str(good), "--non-regression"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("NON-INFERIOR (none, 250 pairs") and "> -2.0 pp" in out
    # the verdict is the summary's: the interval printed (in points) is the one summary.json carries
    ni = summarize(final_records(read_records(good / "records.jsonl")))["conditions"]["none"]["paired"]["non_inferiority"]
    assert ni["verdict"] == "shown" and f"[{100 * ni['lower']:+.1f}, {100 * ni['upper']:+.1f}] pp" in out
    assert f"{ni['guarded_only']} guarded-only, {ni['unguarded_only']} unguarded-only" in out
    # a short run whose arms agree everywhere can no longer pass by being short: inconclusive, exit 3, with the
    # number of pairs that would decide
    agree = write_run(tmp_path / "agree", [episode(t, i, arm, True) for t in range(2) for i in range(5)
                                           for arm in ("unguarded", "guarded")],
                      manifest("agree", tasks=range(2), inits=range(5)))
    proc = run_cli("check", str(agree), "--non-regression")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert proc.stdout.startswith("INCONCLUSIVE (none, 10 pairs; 0 guarded-only, 0 unguarded-only)")
    assert "about 189 pairs would show non-inferiority at 2.0 pp" in proc.stdout
    # a wider margin that the bound clears turns the same run into a pass
    assert cli_main(["check", str(agree), "--non-regression", "--margin", "0.3"]) == 0


def test_check_refuses_what_it_cannot_judge(tmp_path, capsys):
    unguarded = write_run(tmp_path / "u", [episode(0, i, "unguarded", True) for i in range(3)],
                          manifest("u", tasks=[0], inits=range(3), guard=None))
    assert cli_main(["check", str(unguarded), "--non-regression"]) == 2
    assert "--guard on" in capsys.readouterr().err
    assert cli_main(["check", str(unguarded)]) == 2
    assert cli_main(["check", str(tmp_path / "nothing"), "--non-regression"]) == 2


def _agreeing_run(directory: Path, inits: range, **manifest_changes) -> Path:
    """A paired clean run over tasks 0-4 where both arms succeed everywhere: no discordant pair."""
    recs = [episode(t, i, arm, True) for t in range(5) for i in inits for arm in ("unguarded", "guarded")]
    m = manifest(directory.name, tasks=range(5), inits=inits)
    for key, value in manifest_changes.items():
        m["protocol"][key] = value
    return write_run(directory, recs, m)


def test_check_pools_runs_on_disjoint_pairs_and_refuses_what_is_not_one_set(tmp_path, capsys):
    first = _agreeing_run(tmp_path / "first", range(0, 20))  # 100 pairs: too few to show 2 pp at zero discordance
    second = _agreeing_run(tmp_path / "second", range(20, 40))
    whole = _agreeing_run(tmp_path / "whole", range(0, 40))  # the one run that pooling stands for
    for alone in (first, second):
        assert cli_main(["check", str(alone), "--non-regression"]) == 3
    capsys.readouterr()
    # pooled, the 200 pairs clear the 189 that the inconclusive line asks for: the verdict of the single 200-pair run
    assert cli_main(["check", str(first), str(second), "--non-regression"]) == 0
    pooled = capsys.readouterr().out.strip()
    assert pooled.startswith("NON-INFERIOR (none, 200 pairs from 2 runs; 0 guarded-only, 0 unguarded-only)")
    assert cli_main(["check", str(whole), "--non-regression"]) == 0
    assert capsys.readouterr().out.strip() == pooled.replace(" from 2 runs", "")

    def refused(*runs: Path) -> str:
        assert cli_main(["check", *map(str, runs), "--non-regression"]) == 2
        return capsys.readouterr().err

    assert "named twice" in refused(first, first)
    assert "both hold pair libero_spatial|t0|i15|s0|none" in refused(first, _agreeing_run(tmp_path / "o", range(15, 25)))
    longer = _agreeing_run(tmp_path / "longer", range(40, 60), max_steps=400)
    assert "not the same arms (max_steps: 220 vs 400)" in refused(first, longer)
    other_ckpt = _agreeing_run(tmp_path / "ckpt", range(40, 60), backbone_opts={"path": "other"})
    assert "backbone_opts.path: None vs 'other'" in refused(first, other_ckpt)
    stressed = write_run(tmp_path / "stressed", [episode(0, 60, arm, True, stress_id="action_noise@1")
                                                 for arm in ("unguarded", "guarded")],
                         manifest("stressed", tasks=[0], inits=[60], stress=sweep_stress("action_noise", (1,))))
    assert "has no stress condition 'none'" in refused(first, stressed)
    # another harness commit with the same protocol pools, with a note
    m = json.loads((second / "manifest.json").read_text())
    m["git"] = {"commit": "f" * 40, "dirty": False}
    (second / "manifest.json").write_text(json.dumps(m))
    proc = run_cli("check", str(first), str(second), "--non-regression")
    assert proc.returncode == 0 and "different harness builds" in proc.stderr, proc.stderr


# `compare` is tested in tests/test_compare.py.


# -- report -------------------------------------------------------------------------------------------------------


def _expected_plots(run_id: str, conditions: list[str]) -> set[str]:
    slug = lambda x: "".join(ch if ch.isalnum() else "-" for ch in x).strip("-")  # noqa: E731
    return ({f"forest-{slug(run_id)}", f"guard-cost-{slug(run_id)}", f"robustness-{slug(run_id)}-action-noise"}
            | {f"tasks-{slug(run_id)}-{slug(c)}" for c in conditions})


@pytest.fixture(scope="module")
def sweep_report(sweep_run) -> Path:
    assert cli_main(["report", str(sweep_run)]) == 0
    return sweep_run / "report.html"


def test_report_renders_every_section_and_plot(sweep_run, sweep_report):
    html = parse_report(sweep_report)
    conditions = ["none"] + [f"action_noise@{k}" for k in SEVERITIES]
    assert set(html.plots) == _expected_plots("sweep", conditions)
    for name, png in html.plots.items():
        img = Image.open(io.BytesIO(png))
        assert img.format == "PNG" and img.width > 200 and img.height > 100, name
        colours = np.unique(np.asarray(img.convert("RGB")).reshape(-1, 3), axis=0)
        assert len(colours) > 20, f"{name} looks blank"
    for heading in ("Non-regression on the clean condition", "Paired difference (guarded - unguarded)",
                    "Discordant pairs", "Success per arm per task", "Guard interventions and cost",
                    "Robustness curves", "Manifest", "Protocol constants", "Versions"):
        assert heading in html.headings, heading
    text = sweep_report.read_text()
    assert "<script" not in text and "http://" not in text and "https://" not in text  # self-contained
    md = (sweep_run / "report.md").read_text()
    for name in html.plots:
        assert f"(report_plots/{name}.png)" in md and (sweep_run / "report_plots" / f"{name}.png").exists()


def test_report_numbers_are_the_records_numbers(sweep_run, sweep_report):
    ref = independent_summary(sweep_run / "records.jsonl")
    cells = set(parse_report(sweep_report).cells)
    md = (sweep_run / "report.md").read_text()
    for sid, r in ref.items():
        for arm, ra in r["arms"].items():
            k, n = ra["successes"], ra["episodes"]
            lo, hi = ra["wilson"]
            cell = f"{k}/{n} = {100 * k / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"
            assert cell in cells and cell in md, (sid, arm, cell)
        p = r["paired"]
        assert f"{100 * p['difference']:+.1f} pp" in cells
        pv = p["mcnemar_p"]
        assert (f"{pv:.2g}" if pv < 0.001 else f"{pv:.3f}") in cells


def test_report_states_the_clean_verdict_plainly_and_never_shows_a_collapsed_bootstrap(sweep_run, sweep_report):
    md = (sweep_run / "report.md").read_text()
    s = summarize(final_records(read_records(sweep_run / "records.jsonl")))
    clean = s["conditions"]["none"]["paired"]
    ni = clean["non_inferiority"]
    # the constructed clean condition lost one pair and won none: not a regression, not shown either
    assert (ni["guarded_only"], ni["unguarded_only"], ni["verdict"]) == (0, 1, "inconclusive")
    assert f"**Inconclusive. These 100 pairs cannot tell whether the guard costs more than 2.0 points" in md
    assert f"About {ni['pairs_needed']} pairs with this discordance would settle it." in md
    # fewer than 10 discordant pairs: the score interval is the one shown, with the reason, never the bootstrap's
    assert clean["interval"]["method"] == "Tango score" and "only 1 discordant pair" in clean["interval"]["reason"]
    lo, hi = clean["score_interval"]["interval"]
    assert f"| -1.0 pp | [{100 * lo:+.1f}, {100 * hi:+.1f}] | Tango score |" in md
    assert "clean (no stress): Tango score interval, because only 1 discordant pair" in md
    # the severity-3 condition has plenty of discordant pairs: the BCa bootstrap is shown
    assert s["conditions"]["action_noise@3"]["paired"]["interval"]["method"] == "BCa bootstrap"
    # the non-inferiority verdict belongs to the clean condition only: no per-condition verdict column
    assert "non-inferior (margin" not in md


def test_report_says_regression_and_shown(tmp_path):
    bad = _clean_run(tmp_path / "bad", harm=0.2, rescue=0.0, seed_rng=1)
    good = _clean_run(tmp_path / "good", harm=0.0, rescue=0.02, seed_rng=2)
    assert cli_main(["report", str(bad)]) == 0 and cli_main(["report", str(good)]) == 0
    assert "**Regression. The guard makes clean episodes worse" in (bad / "report.md").read_text()
    assert "**Non-inferiority shown. With 95% confidence the guard costs at most" in (good / "report.md").read_text()


def test_combined_report_for_several_runs(tmp_path, sweep_run):
    other = _clean_run(tmp_path / "other", harm=0.0, rescue=0.1, seed_rng=5, inits=range(10))
    out = tmp_path / "combined"
    assert cli_main(["report", str(sweep_run), str(other), "--out", str(out)]) == 0
    html = parse_report(out / "report.html")
    assert "forest-all" in html.plots
    assert {"Run sweep", "Run other"} <= set(html.headings)
    assert not (other / "report.html").exists()  # --out writes one report, not one per run


def test_report_screenshot_in_headless_chromium(sweep_report, tmp_path):
    shot = tmp_path / "shot.png"
    proc = chromium("--window-size=1280,2400", f"--screenshot={shot}", sweep_report.as_uri())
    assert shot.exists(), proc.stderr[-2000:]
    img = Image.open(shot).convert("RGB")
    assert img.size == (1280, 2400)
    pixels = np.asarray(img).reshape(-1, 3).astype(int)
    # The guarded arm's colour (tab:blue, 31,119,180) only appears in the plots: finding it proves the embedded
    # PNGs were decoded and drawn, not just the tables.
    blue = np.all(np.abs(pixels - [31, 119, 180]) <= 8, axis=1).sum()
    assert blue > 500, blue
    assert (pixels.std(axis=0) > 20).all()  # not a blank page


def test_report_of_an_unguarded_run_and_of_errors(tmp_path):
    err = {"type": "BadAction", "message": "action is not finite", "phase": "step", "where": "x.py:1"}
    recs = [episode(t, i, "unguarded", (t + i) % 3 == 0, error=err if (t, i) == (1, 2) else None)
            for t in range(2) for i in range(6)]
    run = write_run(tmp_path / "solo", recs, manifest("solo", tasks=range(2), inits=range(6), guard=None))
    assert cli_main(["report", str(run)]) == 0
    html = parse_report(run / "report.html")
    assert set(html.plots) == {"tasks-solo-none"}  # no pairs: no forest plot, no guard cost
    assert "Paired difference (guarded - unguarded)" not in html.headings
    md = (run / "report.md").read_text()
    assert "1 episode(s) ended with an error (BadAction); they count as failures." in md
    assert "| guard | none (unguarded only) |" in md


def test_check_and_report_say_when_they_read_a_run_short_of_its_plan(tmp_path):
    run = _clean_run(tmp_path / "run", harm=0.0, rescue=0.02, seed_rng=2)
    proc = run_cli("check", str(run), "--non-regression")
    assert proc.returncode == 0 and "note:" not in proc.stderr
    assert cli_main(["report", str(run)]) == 0 and "Unfinished:" not in (run / "report.md").read_text()
    records = read_records(run / "records.jsonl")
    write_records_atomic(run / "records.jsonl", records[:-100])  # a run still writing its last 50 pairs
    proc = run_cli("check", str(run), "--non-regression")
    assert f"note: {run} holds {len(records) - 100} of its {len(records)} planned episodes" in proc.stderr
    assert "(none, 200 pairs;" in proc.stdout  # judged on the pairs written so far
    assert cli_main(["report", str(run)]) == 0
    unfinished = f"Unfinished: {run.name} holds {len(records) - 100} of its {len(records)} planned episodes"
    assert unfinished in (run / "report.md").read_text()
