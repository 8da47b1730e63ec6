"""Records of a run are the same for any number of workers; a worker builds one env per task and reuses it."""

from __future__ import annotations

import json

from tests import throughput_runs as runs


def test_one_worker_reuses_its_env_and_pairs_see_the_same_scene():
    out, records = runs.reference()
    assert len(records) == 4 and all(r["error"] is None for r in records)
    # One env for 2 init states x 2 arms.
    assert json.loads((out / "summary.json").read_text())["env_constructions"] == 1
    by_arm = {(r["init_index"], r["arm"]): r["actions_digest"] for r in records}
    # The identity guard changes nothing, and both arms start from the same scene (fixture placement included),
    # so a backbone whose actions depend on every frame commands the same trajectory in both arms.
    for init in (0, 1):
        assert by_arm[(init, "unguarded")] == by_arm[(init, "guarded")]
    assert by_arm[(0, "unguarded")] != by_arm[(1, "unguarded")]


def test_two_workers_give_the_same_records(tmp_path):
    _, reference = runs.reference()
    records = runs.run(tmp_path / "two", "--workers", "2")
    assert records == reference
    # The second worker started at init state 1 (it replayed reset 0 to get the official generator state).
    assert json.loads((tmp_path / "two" / "summary.json").read_text())["env_constructions"] == 2
