"""scripts/verifier_shift_campaign.sh: the verifier, random-of-K and the privileged ceiling on the same paired episodes.

The campaign's point is the pairing: the random and ceiling runs reuse the verifier run's unguarded records, so the
three guarded arms are compared against one unguarded arm. Here it runs for real on a short horizon (wiring, not a
number): a verifier trained on a dump of the random backbone, then the campaign under the action preset.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from harness.results.records import read_records
from tests.conftest import REPO, run_cli

SCRIPT = REPO / "scripts" / "verifier_shift_campaign.sh"
RUN = ("--suite", "spatial", "--tasks", "0", "--backbone", "random", "--max-steps", "16")


def _campaign(out: Path, verifier: Path, **env: str) -> subprocess.CompletedProcess:
    bin_dir = Path(sys.executable).parent
    full_env = {**os.environ, "RCRM_HARNESS": str(bin_dir / "rcrm-harness"), "RCRM_PYTHON": sys.executable,
                "INITS": "0-1", "K": "3", "PROPOSAL": "mix", "SAMPLES": "2", **env}
    return subprocess.run(["bash", str(SCRIPT), str(out), "t0", str(verifier), *RUN], capture_output=True,
                          text=True, env=full_env, cwd=REPO, timeout=900)


def test_the_three_guarded_arms_share_one_unguarded_arm_and_say_which_is_privileged(tmp_path: Path) -> None:
    dump_run, model = tmp_path / "r0.run", tmp_path / "verifier.pt"
    proc = run_cli(*RUN, "--init", "fresh:2@0", "--stress", "action", "--workers", "1", "--no-progress",
                   "--only-arm", "guarded",
                   "--guard", "sample", "--guard-opt", "k=3", "--guard-opt", "label=expert",
                   "--guard-opt", f"dump={dump_run / 'dump'}", "--out", str(dump_run))
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("verifier", "train", "--data", str(dump_run / "dump"), "--out", str(model), "--epochs", "1",
                   "--heldout", "0.5")
    assert proc.returncode == 0, proc.stderr
    # the card names the condition the training episodes ran under (from their records)
    assert "Trained on: conditions action@3; proposals perturb; K 3;" in model.with_suffix(".card.md").read_text()

    out = tmp_path / "camp"
    done = _campaign(out, model, ARMS="verifier random last ceiling")
    assert done.returncode == 0, done.stdout + done.stderr
    runs = {arm: out / f"t0-{arm}-mix-k3-action-s3" for arm in ("verifier", "random", "last", "ceiling")}
    records = {arm: read_records(run / "records.jsonl") for arm, run in runs.items()}

    def unguarded(arm: str) -> list[tuple]:
        return sorted((r.init_index, r.success, r.steps, r.stress_id) for r in records[arm] if r.arm == "unguarded")

    assert len(unguarded("verifier")) == 2
    assert unguarded("random") == unguarded("verifier") == unguarded("last") == unguarded("ceiling")
    guards = {arm: {r.guard for r in records[arm] if r.arm == "guarded"} for arm in runs}
    assert guards["verifier"] == {"sample:verifier:k3:mix:sigma0.1"}
    assert guards["random"] == {"sample:random:k3:mix:sigma0.1"}
    assert guards["last"] == {"sample:last:k3:mix:sigma0.1"}
    assert guards["ceiling"] == {"sample:expert:k3:mix:sigma0.1:privileged"}
    manifests = {arm: json.loads((run / "manifest.json").read_text()) for arm, run in runs.items()}
    assert [manifests[a]["guard"]["privileged"] for a in ("verifier", "random", "last", "ceiling")] == \
        [False, False, False, True]
    last = [d["chosen"] for r in records["last"] if r.arm == "guarded" for d in r.guard_report["decisions"]]
    assert last and set(last) == {2}
    assert manifests["random"]["reused_unguarded_from"] == str(runs["verifier"])
    # under the action preset each re-query is a fresh draw of the channel: the K candidates differ, and the
    # options the reused runs were given (samples) are the ones their guarded arms ran with
    assert {manifests[a]["protocol"]["guard_opts"]["samples"] for a in runs} == {"2"}
    decisions = [d for r in records["random"] if r.arm == "guarded" for d in r.guard_report["decisions"]]
    assert decisions and all(d["k"] == 3 for d in decisions) and any(d["spread"]["pairwise"] > 0 for d in decisions)

    # clean, with the vote (sigma 0), a deterministic backbone's K candidates are one chunk and its vote, which is
    # the chunk itself where its gripper commands are +-1 (the random backbone's): the guarded arm executes exactly
    # what the unguarded arm executes, whatever the verifier scores
    clean = _campaign(out, model, FAMILIES="none", ARMS="verifier", SIGMA="0")
    assert clean.returncode == 0, clean.stdout + clean.stderr
    recs = read_records(out / "t0-verifier-mix-k3-clean" / "records.jsonl")
    by_arm = {arm: sorted((r.init_index, r.actions_digest) for r in recs if r.arm == arm)
              for arm in ("unguarded", "guarded")}
    assert {r.stress_id for r in recs} == {"none"} and len(by_arm["guarded"]) == 2
    assert by_arm["guarded"] == by_arm["unguarded"]

    # a second call finds every summary and runs nothing
    again = _campaign(out, model, ARMS="verifier random last ceiling")
    assert again.returncode == 0 and "t0-verifier" not in again.stdout


def test_a_missing_verifier_is_refused_in_one_line_before_anything_is_written(tmp_path: Path) -> None:
    done = _campaign(tmp_path / "camp", tmp_path / "nope.pt")
    assert done.returncode == 2 and not (tmp_path / "camp").exists()
    assert done.stderr.strip().splitlines() == [
        f"verifier_shift_campaign.sh: no verifier at {tmp_path / 'nope.pt'} (scripts/verifier_rest.sh trains one)"]
