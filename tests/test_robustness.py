"""Nothing lost, nothing silent: real processes, the real simulator, faults injected by `tests/faulty_plugins.py`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.results.records import read_records
from tests.conftest import REPO, run_cli

FAULTY = ["--plugin", "tests.faulty_plugins"]


def short_run(*extra: str, episodes: int = 2, max_steps: int = 12, workers: str = "1") -> list[str]:
    return ["--suite", "spatial", "--tasks", "0", "--episodes", str(episodes), "--max-steps", str(max_steps),
            "--workers", workers, "--no-progress", *FAULTY, *extra]


def records_of(out: Path):
    return read_records(out / "records.jsonl")


@pytest.mark.parametrize(
    "backbone, error_type, phase, text, steps",
    [
        ("test-raises", "RuntimeError", "query", "backbone exploded on purpose", 4),
        ("test-nan", "BadAction", "step", "action is not finite", 5),  # NaN in row 1: row 0 still ran
        ("test-shape", "BadChunk", "query", "returned shape (4, 6); expected (k, 7)", 4),
    ],
)
def test_a_faulty_backbone_gives_an_error_record_and_the_run_goes_on(tmp_path, backbone, error_type, phase, text, steps):
    out = tmp_path / "run"
    # the fault happens only in init state 0; init state 1 must still run normally afterwards
    proc = run_cli(*short_run("--backbone", backbone, "--backbone-opt", "at_query=1", "--backbone-opt", "init=0",
                              "--out", str(out), workers="0"))
    assert proc.returncode == 0, proc.stderr
    first, second = records_of(out)
    assert (first.init_index, second.init_index) == (0, 1)
    assert first.error is not None and not first.success
    assert first.error["type"] == error_type and first.error["phase"] == phase and text in first.error["message"]
    assert first.steps == steps  # the chunk of query 0 ran, the fault came at query 1; nothing bad was executed
    assert second.error is None and second.steps == 12
    summary = json.loads((out / "summary.json").read_text())
    assert summary["conditions"]["none"]["arms"]["unguarded"]["errors"] == 1


def test_out_of_bounds_actions_pass_to_robosuite_by_default_and_are_counted(tmp_path):
    out = tmp_path / "run"
    proc = run_cli(*short_run("--backbone", "test-oob", "--backbone-opt", "at_query=1", "--save-trajectories",
                              "--out", str(out), episodes=1, workers="0"))
    assert proc.returncode == 0, proc.stderr
    (rec,) = records_of(out)
    assert rec.error is None and rec.out_of_bounds_actions == 1 and rec.steps == 12
    import numpy as np

    assert np.load(out / rec.trajectory)["executed"][4, 0] == 1.5  # handed on unchanged: robosuite clips it
    summary = json.loads((out / "summary.json").read_text())
    arm = summary["conditions"]["none"]["arms"]["unguarded"]
    assert arm["out_of_bounds_actions"] == 1 and arm["episodes_out_of_bounds"] == 1
    protocol = json.loads((out / "manifest.json").read_text())["protocol"]
    assert protocol["action_bounds"] == "pass" and protocol["official_action_bounds"] is True


def test_failing_on_out_of_bounds_actions_is_an_opt_in_departure(tmp_path):
    out = tmp_path / "run"
    proc = run_cli(*short_run("--backbone", "test-oob", "--backbone-opt", "at_query=1", "--action-bounds", "fail",
                              "--out", str(out), episodes=1, workers="0"))
    assert proc.returncode == 0, proc.stderr
    (rec,) = records_of(out)
    assert rec.error["type"] == "BadAction" and "action outside [-1, 1] on axes [0]" in rec.error["message"]
    assert rec.steps == 4 and not rec.success
    assert json.loads((out / "manifest.json").read_text())["protocol"]["official_action_bounds"] is False


def test_robosuite_clips_what_the_default_passes_through(spatial_suite):
    """Why `pass` is the official loop: an out-of-bounds action moves the simulator exactly as its clipped copy."""
    import numpy as np

    from harness.pipeline.episode import check_action

    action = np.array([1.7, -2.5, 0.3, 0.0, 1.2, 0.0, 0.6])
    assert check_action(action, "pass")[1] and check_action(np.clip(action, -1, 1), "pass")[1] is False
    states = []
    for sent in (action, np.clip(action, -1, 1) * np.array([1, 1, 1, 1, 1, 1, 1 / 0.6])):
        env = spatial_suite.make_env(0)
        env.reset(spatial_suite.init_states(0)[0], 0)
        for _ in range(3):
            env.step(sent)
        states.append(env.state())
        env.close()
    assert np.array_equal(states[0], states[1])


def test_a_hung_episode_times_out_and_the_run_finishes(tmp_path):
    out = tmp_path / "run"
    proc = run_cli(*short_run("--backbone", "test-hang", "--backbone-opt", "at_query=1", "--backbone-opt", "init=0",
                              "--episode-timeout", "15", "--out", str(out)))
    assert proc.returncode == 0, proc.stderr
    hung, fine = records_of(out)
    assert hung.error["type"] == "EpisodeTimeout" and not hung.success and hung.init_index == 0
    assert fine.error is None and fine.steps == 12


def test_a_killed_worker_is_replaced_and_its_episode_retried(tmp_path):
    out = tmp_path / "run"
    markers = tmp_path / "markers"
    proc = run_cli(*short_run("--backbone", "test-crash-once", "--backbone-opt", "at_query=1",
                              "--backbone-opt", "init=0", "--backbone-opt", f"marker_dir={markers}", "--out", str(out)))
    assert proc.returncode == 0, proc.stderr
    records = records_of(out)
    assert [(r.init_index, r.attempt) for r in records] == [(0, 1), (0, 2), (1, 1)]
    crashed, retried, other = records
    assert crashed.error["type"] == "WorkerCrashed" and "SIGKILL" in crashed.error["message"] and not crashed.success
    assert retried.error is None and retried.steps == 12
    assert other.error is None
    pid = int((markers / "crashed-t0-i0-unguarded").read_text())
    assert pid != os.getpid()
    # statistics count the final attempt only
    summary = json.loads((out / "summary.json").read_text())
    assert summary["conditions"]["none"]["arms"]["unguarded"]["episodes"] == 2


def test_a_worker_that_always_dies_is_never_a_success(tmp_path):
    out = tmp_path / "run"
    proc = run_cli(*short_run("--backbone", "test-crash-always", "--backbone-opt", "at_query=1",
                              "--backbone-opt", "init=0", "--retries", "1", "--out", str(out)))
    assert proc.returncode == 0, proc.stderr
    records = records_of(out)
    assert [(r.init_index, r.attempt, r.error["type"] if r.error else None) for r in records] == [
        (0, 1, "WorkerCrashed"), (0, 2, "WorkerCrashed"), (1, 1, None)]
    assert not any(r.success for r in records[:2])


def _comparable(records):
    return sorted((json.dumps(r.comparable(), sort_keys=True) for r in records))


def test_kill_minus_9_then_resume_equals_an_uninterrupted_run(tmp_path):
    args = short_run("--backbone", "test-raises", "--backbone-opt", "at_query=10000", "--backbone-opt", "slow_s=0.4",
                     "--guard", "on", episodes=3, max_steps=16)
    whole = tmp_path / "whole"
    assert run_cli(*args, "--out", str(whole)).returncode == 0

    cut = tmp_path / "cut"
    env = dict(os.environ)
    victim = subprocess.Popen([sys.executable, "-m", "harness.cli", *args, "--out", str(cut)], cwd=str(REPO), env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            path = cut / "records.jsonl"
            if path.exists() and path.read_text().count("\n") >= 2:
                break
            time.sleep(0.2)
        else:
            pytest.fail("the run never wrote two records")
    finally:
        # the whole process group (the run and its workers), as a pre-empted node would lose them
        os.killpg(victim.pid, signal.SIGKILL)
        victim.wait(timeout=30)
    partial = records_of(cut)
    assert 2 <= len(partial) < 6
    resumed = run_cli(*args, "--resume", str(cut))
    assert resumed.returncode == 0, resumed.stderr
    assert "already done" in resumed.stderr
    final = records_of(cut)
    assert len(final) == 6 and len({r.episode_key for r in final}) == 6
    assert _comparable(final) == _comparable(records_of(whole))
    # the finished file is in plan order, as an uninterrupted run writes it
    assert [(r.init_index, r.arm) for r in final] == [(r.init_index, r.arm) for r in records_of(whole)]


def test_resume_after_a_torn_last_line(tmp_path):
    args = short_run("--backbone", "zero", episodes=2, max_steps=5, workers="0")
    out = tmp_path / "run"
    assert run_cli(*args, "--out", str(out)).returncode == 0
    path = out / "records.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(lines[0] + lines[1][:25])  # the second record was cut mid-write
    proc = run_cli(*args, "--resume", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "torn final line" in proc.stderr
    records = records_of(out)
    assert [r.init_index for r in records] == [0, 1]
    # the manifest says which code ran the episode the resume added (and a resume with nothing to do adds nothing)
    import json

    notes = json.loads((out / "manifest.json").read_text())["resumptions"]
    assert len(notes) == 1 and notes[0]["episodes"] == 1 and notes[0]["git"] and "--resume" in notes[0]["command"]
    assert run_cli(*args, "--resume", str(out)).returncode == 0
    assert len(json.loads((out / "manifest.json").read_text())["resumptions"]) == 1
