"""`rcrm-harness rest`: a short real loop (two rounds of a few episodes) runs end to end and reconnects its models."""

from __future__ import annotations

import json

from harness.results.records import read_records
from harness.pipeline.plan import final_records
from tests.conftest import run_cli


def test_a_short_real_loop_collects_labels_fits_and_reconnects(tmp_path):
    out = tmp_path / "value"
    proc = run_cli("rest", "--suite", "spatial", "--tasks", "0", "--init", "fresh:3", "--stress", "gripper-flip",
                   "--rounds", "2", "--max-steps", "48", "--workers", "1", "--no-progress", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "rest.json").read_text())["rounds"]
    assert [r["round"] for r in summary] == [1, 2]
    for r in summary:
        records = final_records(read_records(out / f"round-{r['round']}.run" / "records.jsonl"))
        guarded = [x for x in records if x.arm == "guarded"]
        # collection runs the recording guard's arm alone; one transition per executed action of every episode
        assert len(guarded) == len(records) == 3
        assert r["transitions"] == sum(x.steps for x in guarded) == 3 * 48
        card = json.loads((out / f"round-{r['round']}" / "model_card.json").read_text())
        assert card["rounds"] == list(range(1, r["round"] + 1)) and card["filter"]["drop_errors"] is True
        assert {"brier", "ece", "auc", "value_ranking_accuracy"} <= set(card["metrics"])
    # round 2's guard scored with round 1's channels (reconnect)
    round2 = final_records(read_records(out / "round-2.run" / "records.jsonl"))
    report = next(x.guard_report for x in round2 if x.arm == "guarded")
    assert {"neural", "value"} <= set(report["channels"])
    manifest = json.loads((out / "round-2.run" / "manifest.json").read_text())
    assert str(out / "round-1" / "neural.npz") in json.dumps(manifest)
    assert "round 2:" in proc.stderr and "failure predictor Brier" in proc.stderr
    # the recording guard changed nothing: round 1's episodes are the unguarded backbone's, action for action
    plain = run_cli("--suite", "spatial", "--tasks", "0", "--init", "fresh:3@0", "--stress", "gripper-flip",
                    "--max-steps", "48", "--seed", "0", "--workers", "1", "--no-progress", "--out", str(tmp_path / "plain"))
    assert plain.returncode == 0, plain.stderr
    unguarded = {x.pair_key: x.actions_digest for x in read_records(tmp_path / "plain" / "records.jsonl")}
    round1 = final_records(read_records(out / "round-1.run" / "records.jsonl"))
    assert len(unguarded) == 3 and {x.pair_key: x.actions_digest for x in round1} == unguarded


def test_rest_refuses_bad_input_in_one_line(tmp_path):
    proc = run_cli("rest", "--suite", "spatial", "--rounds", "0", "--out", str(tmp_path / "v"))
    assert proc.returncode == 2 and "--rounds 0" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = run_cli("rest", "--suite", "spatial")
    assert proc.returncode == 2 and "--out is required" in proc.stderr


def test_each_round_collects_on_placements_of_its_own():
    from harness.plugins.rcrm.rest.command import round_init

    assert [round_init("fresh:20", r) for r in (1, 2, 3)] == ["fresh:20@0", "fresh:20@1", "fresh:20@2"]
    assert round_init("fresh:5@7", 2) == "fresh:5@8" and round_init("0-9", 3) == "0-9"
