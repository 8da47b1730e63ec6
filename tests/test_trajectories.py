"""`--save-trajectories` writes what was executed and proposed; replaying it reproduces the episode exactly."""

from __future__ import annotations

import numpy as np

from harness.results.records import read_records
from tests.conftest import run_cli

COMMON = ["--suite", "spatial", "--tasks", "0", "--init", "2", "--max-steps", "30", "--workers", "0", "--no-progress"]


def test_saved_trajectory_replays_to_the_same_episode(tmp_path):
    first = tmp_path / "first"
    proc = run_cli(*COMMON, "--backbone", "random", "--backbone-opt", "chunk_size=5", "--seed", "3",
                   "--save-trajectories", "--out", str(first))
    assert proc.returncode == 0, proc.stderr
    (rec,) = read_records(first / "records.jsonl")
    assert rec.trajectory is not None
    with np.load(first / rec.trajectory) as data:
        executed = data["executed"]
        proposals, offsets = data["proposals"], data["proposal_offsets"]
        steps = data["proposal_step"]
    assert executed.shape == (rec.steps, 7) == (30, 7)
    # six queries of five actions, all executed as proposed (no stress, no guard)
    assert list(steps) == [0, 5, 10, 15, 20, 25] and list(offsets) == [0, 5, 10, 15, 20, 25, 30]
    np.testing.assert_array_equal(proposals, executed)

    replay = tmp_path / "replay"
    proc = run_cli(*COMMON, "--backbone", "replay", "--backbone-opt", f"trajectory={first / rec.trajectory}",
                   "--out", str(replay))
    assert proc.returncode == 0, proc.stderr
    (again,) = read_records(replay / "records.jsonl")
    assert (again.actions_digest, again.steps, again.success) == (rec.actions_digest, rec.steps, rec.success)


def test_replay_without_a_trajectory_is_a_usage_error(tmp_path):
    proc = run_cli(*COMMON, "--backbone", "replay", "--backbone-opt", f"trajectory={tmp_path / 'none.npz'}",
                   "--out", str(tmp_path / "r"))
    assert proc.returncode == 2 and "no trajectory file" in proc.stderr
    assert not (tmp_path / "r").exists()
