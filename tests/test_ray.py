"""`--executor ray` on a private local Ray instance: the same records as the local pool, and the same resume."""

from __future__ import annotations

import json

from harness.records import read_records, write_records_atomic
from tests import throughput_runs as runs


def test_ray_executor_gives_the_local_records_and_resumes(tmp_path):
    _, reference = runs.reference()
    out = tmp_path / "ray"
    assert runs.run(out, "--executor", "ray", "--workers", "2") == reference
    assert json.loads((out / "summary.json").read_text())["env_constructions"] == 2

    # An interrupted run: only the first two records reached the file. Resuming runs exactly the other two.
    kept = read_records(out / "records.jsonl")[:2]
    write_records_atomic(out / "records.jsonl", kept)
    done = runs.run_cli("run", "--resume", str(out), "--executor", "ray", "--workers", "1", "--no-progress")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "(2 already done)" in done.stderr
    assert runs.comparable(out) == reference


def test_a_crash_record_says_what_the_backbone_declares_under_either_executor(tmp_path):
    """One scheduler makes every crash record: under Ray as locally, a privileged backbone's says privileged."""
    for executor in ("local", "ray"):
        out = tmp_path / executor
        proc = runs.run_cli("run", "--suite", "spatial", "--tasks", "0", "--episodes", "1", "--max-steps", "12",
                            "--workers", "1", "--no-progress", "--plugin", "tests.faulty_plugins",
                            "--backbone", "test-crash-always", "--backbone-opt", "at_query=1",
                            "--backbone-opt", "privileged=true", "--retries", "0", "--executor", executor,
                            "--out", str(out))
        assert proc.returncode == 0, proc.stderr[-3000:]
        (record,) = read_records(out / "records.jsonl")
        assert record.error["type"] == "WorkerCrashed" and record.privileged is True, executor
