"""`compare A B`: any two runs (two backbones, guards, harness versions) on the pairs both share, with the paired
statistics of a guarded/unguarded pair; protocol differences said exactly, with the pairs that could still be compared
and the flags that compare them. Constructed run directories (real manifests, real records) and one real pair of runs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from scipy import stats as sps

from harness.cli import main as cli_main
from harness.results.records import read_records, write_records_atomic
from harness.results.stats import holm, non_inferiority, score_interval
from tests.conftest import run_cli
from tests.report_runs import episode, manifest, paired_records, sweep_stress, write_run

TASKS = range(5)
STRESSED = "action_noise@3"
# Per condition, which of the 100 shared pairs flip between A and B: (B-only successes, A-only successes).
DISCORDANT = {"none": (12, 2), STRESSED: (0, 5)}


def constructed(directory: Path, backbone: str, inits: range, *, b_side: bool, run_id: str = "same-id",
                stress: dict | None = None) -> Path:
    """An unguarded run. Pair j (task-major over the first 20 init states) succeeds in A when j is even; B equals A
    except that its first b_only of A's failures succeed and its first a_only of A's successes fail."""
    records = []
    for sid, (b_only, a_only) in DISCORDANT.items():
        failures = successes = 0
        for t in TASKS:
            for i in inits:
                j = t * 20 + i
                success = j % 2 == 0
                if b_side and i < 20:
                    if not success and failures < b_only:
                        failures += 1
                        success = True
                    elif success and successes < a_only:
                        successes += 1
                        success = False
                rec = episode(t, i, "unguarded", success, stress_id=sid, run_id=run_id)
                records.append(dataclasses.replace(rec, backbone=backbone))
    m = manifest(run_id, tasks=TASKS, inits=inits, guard=None, backbone=backbone,
                 stress=stress or sweep_stress("action_noise", [3]))
    return write_run(directory, records, m)


@pytest.fixture
def two_backbones(tmp_path):
    a = constructed(tmp_path / "runs" / "zero-run", "zero", range(20), b_side=False)
    b = constructed(tmp_path / "copy" / "random-run", "random", range(25), b_side=True)
    return a, b


def _edit_manifest(run: Path, change) -> None:
    m = json.loads((run / "manifest.json").read_text())
    change(m)
    (run / "manifest.json").write_text(json.dumps(m))


def test_two_backbones_are_compared_on_the_pairs_both_runs_share(two_backbones, tmp_path):
    a, b = two_backbones
    out = tmp_path / "cmp.json"
    proc = run_cli("compare", str(a), str(b), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    # named by path: both manifests carry the same run id
    assert (result["run_a"], result["run_b"]) == (str(a), str(b))
    assert "backbone: 'zero' vs 'random'" in result["differs"]
    assert result["pairs"] == 200 and result["only_a"] == 0 and result["only_b"] == 2 * 5 * 5  # B's init states 20-24
    p_values = []
    for sid, (b_only, a_only) in DISCORDANT.items():
        c = result["conditions"][sid]
        assert (c["pairs"], c["b_only"], c["a_only"]) == (100, b_only, a_only)
        assert c["a"]["successes"] == 50 and c["b"]["successes"] == 50 + b_only - a_only
        assert c["difference"] == pytest.approx((b_only - a_only) / 100)  # a fraction in JSON
        assert c["score_interval"]["interval"] == pytest.approx(score_interval(b_only, a_only, 100).as_list())
        exact = sps.binomtest(b_only, b_only + a_only, 0.5).pvalue
        assert c["mcnemar"]["p_two_sided"] == pytest.approx(exact, rel=1e-12)
        p_values.append(exact)
    assert [result["conditions"][s]["mcnemar"]["p_holm"] for s in DISCORDANT] == pytest.approx(holm(p_values))
    assert result["conditions"]["none"]["mcnemar"]["p_holm"] == pytest.approx(min(1.0, 2 * p_values[0]))
    ni = result["non_inferiority"]
    expected = non_inferiority(12, 2, 100, 0.02)
    assert ni["condition"] == "none" and ni["verdict"] == expected.verdict == "shown"
    assert ni["lower"] == pytest.approx(expected.lower)
    assert "unguarded_agreement" not in result  # other backbones: their unguarded arms are what is compared
    # the screen speaks percentage points
    lo, hi = score_interval(12, 2, 100).as_list()
    line = next(x for x in proc.stdout.splitlines() if x.startswith("  none:"))
    assert f"A 50/100, B 60/100, B - A +10.0 pp, 95% score interval [{100 * lo:+.1f}, {100 * hi:+.1f}] pp" in line
    assert proc.stdout.splitlines()[0].startswith(f"compare B = {b} (unguarded arm, backbone random")
    assert "A has 0 and B has 50 that the other run lacks" in proc.stdout
    assert f"non-inferiority of B to A on the clean condition (margin 2 pp): shown: lower bound {100 * lo:+.1f} pp" \
        in proc.stdout


def test_a_protocol_difference_in_every_pair_is_said_exactly_and_compared_when_accepted(two_backbones, tmp_path,
                                                                                        capsys):
    a, b = two_backbones
    _edit_manifest(b, lambda m: (m["protocol"].update(max_steps=100), m["protocol"]["versions"].update(mujoco="9.9")))
    assert cli_main(["compare", str(a), str(b)]) == 2
    captured = capsys.readouterr()
    (line,) = captured.err.strip().splitlines()
    assert captured.out == "" and "the protocol differs in every pair (max_steps: 220 vs 100; versions.mujoco: " in line
    assert "'9.9'), so no pair can be compared as it is; --accept max_steps --accept versions" in line
    out = tmp_path / "cmp.json"
    assert cli_main(["compare", str(a), str(b), "--accept", "max_steps", "--accept", "versions",
                     "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["pairs"] == 200 and result["accepted"][0] == "max_steps: 220 vs 100"
    assert "accepted protocol differences (--accept): max_steps: 220 vs 100" in capsys.readouterr().out
    assert cli_main(["compare", str(a), str(b), "--accept", "max_step"]) == 2
    assert "--accept max_step: not a protocol key" in capsys.readouterr().err


def test_a_condition_defined_differently_names_the_pairs_that_can_still_be_compared(two_backbones, tmp_path, capsys):
    a, b = two_backbones
    _edit_manifest(b, lambda m: m["protocol"]["stress"][STRESSED][0]["params"].update(sigma=0.2))
    assert cli_main(["compare", str(a), str(b)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"condition(s) {STRESSED} are defined differently (stress {STRESSED} action_noise.params.sigma: " in line
    assert "the conditions defined alike (none) can be compared with --comparable-only" in line
    out = tmp_path / "cmp.json"
    assert cli_main(["compare", str(a), str(b), "--comparable-only", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert list(result["conditions"]) == ["none"] and list(result["left_out_conditions"]) == [STRESSED]
    assert result["conditions"]["none"]["mcnemar"]["p_holm"] == result["conditions"]["none"]["mcnemar"]["p_two_sided"]
    assert cli_main(["compare", str(a), str(b), "--accept", "stress", "--json", str(out)]) == 0
    assert len(json.loads(out.read_text())["conditions"]) == 2


def test_overlapping_init_lists_are_compared_on_the_overlap_and_disjoint_runs_are_refused(tmp_path, capsys):
    a = constructed(tmp_path / "a", "zero", range(20), b_side=False)
    b = constructed(tmp_path / "b", "zero", range(25), b_side=True)
    _edit_manifest(b, lambda m: m.update(harness_version="0.2.0"))
    out = tmp_path / "cmp.json"
    assert cli_main(["compare", str(a), str(b), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["pairs"] == 200 and result["differs"][0].startswith("harness: 0.1.0 (git ")
    assert " vs 0.2.0 (git " in result["differs"][0]
    # same backbone: the unguarded arms are compared with each other, and these differ by construction
    assert result["unguarded_agreement"]["success_differs"] == sum(x + y for x, y in DISCORDANT.values())
    capsys.readouterr()
    _edit_manifest(b, lambda m: m["protocol"].update(seed=1))
    other_seed = [dataclasses.replace(r, seed=1, pair_key=r.pair_key.replace("|s0|", "|s1|"))
                  for r in read_records(b / "records.jsonl")]
    write_records_atomic(b / "records.jsonl", other_seed)
    assert cli_main(["compare", str(a), str(b)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "they share no pair (seed: 0 vs 1)" in line


def test_two_guard_variants_keep_the_a_a_check(tmp_path):
    import numpy as np

    def run(directory: Path, guard: str, rescue: float) -> Path:
        recs = paired_records(np.random.default_rng(3), tasks=TASKS, inits=range(20), p_unguarded=lambda t: 0.7,
                              rescue=rescue, harm=0.0, run_id="x", guard=guard)
        m = manifest("x", tasks=TASKS, inits=range(20))
        m["protocol"]["guard"] = guard
        return write_run(directory, recs, m)

    a, b = run(tmp_path / "a", "identity", 0.0), run(tmp_path / "b", "rcrm", 0.5)
    out = tmp_path / "cmp.json"
    proc = run_cli("compare", str(a), str(b), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    c = result["conditions"]["none"]
    assert c["a_only"] == 0 and c["b_only"] > 0 and c["pairs"] == 100
    assert result["unguarded_agreement"] == {"pairs": 100, "success_differs": 0, "digest_differs": 0}
    assert "guard: 'identity' vs 'rcrm'" in result["differs"] and "A/A: the unguarded arms differ in 0 of 100" in proc.stdout


def test_two_real_runs_with_different_backbones(tmp_path):
    common = ("--suite", "spatial", "--tasks", "0", "--max-steps", "5", "--workers", "0", "--no-progress")
    zero = run_cli(*common, "--backbone", "zero", "--episodes", "2", "--out", str(tmp_path / "zero"))
    random = run_cli(*common, "--backbone", "random", "--episodes", "3", "--out", str(tmp_path / "random"))
    assert zero.returncode == 0 and random.returncode == 0, zero.stderr + random.stderr
    proc = run_cli("compare", str(tmp_path / "zero"), str(tmp_path / "random"), "--json", str(tmp_path / "c.json"))
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "c.json").read_text())
    assert result["pairs"] == 2 and result["only_b"] == 1
    assert "backbone: 'zero' vs 'random'" in result["differs"]
    assert "backbone_opts.chunk_size: None vs '8'" not in result["differs"]  # defaults are not options
    assert result["non_inferiority"]["pairs"] == 2


def test_a_run_short_of_its_plan_is_named_unfinished_and_its_unrecorded_digest_is_no_difference(two_backbones,
                                                                                                 tmp_path):
    a, b = two_backbones
    out = tmp_path / "cmp.json"
    for run in (a, b):  # the same checkpoint, as a finished run records it
        _edit_manifest(run, lambda m: m["backbone"].update(loaded={"describe": {"checkpoint_digest": "d1"}}))
    assert run_cli("compare", str(a), str(b), "--json", str(out)).returncode == 0
    assert json.loads(out.read_text())["unfinished"] == []  # both hold every episode they planned
    # B still running: 30 of its 250 episodes not written yet, and no digest in its manifest until it ends
    kept = read_records(b / "records.jsonl")[:-30]
    write_records_atomic(b / "records.jsonl", kept)
    _edit_manifest(b, lambda m: m["backbone"].pop("loaded"))
    proc = run_cli("compare", str(a), str(b), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    (note,) = result["unfinished"]
    assert note.startswith(f"{b} holds {len(kept)} of its 250 planned episodes (still running, or stopped")
    assert f"  unfinished: {note}" in proc.stdout.splitlines()
    assert not any(d.startswith("checkpoint_digest") for d in result["differs"])
    # two recorded digests that differ are a difference
    _edit_manifest(b, lambda m: m["backbone"].update(loaded={"describe": {"checkpoint_digest": "d2"}}))
    assert run_cli("compare", str(a), str(b), "--json", str(out)).returncode == 0
    assert "checkpoint_digest: 'd1' vs 'd2'" in json.loads(out.read_text())["differs"]
