"""The run the worker and Ray tests compare against: one local worker, computed once per test session."""

from __future__ import annotations

import tempfile
from pathlib import Path

from harness.results.records import read_records
from tests.conftest import run_cli

# A camera backbone whose actions depend on every frame, both arms (identity guard), two init states, short
# episodes: records certify the frames, the pairing and the reset of each init state.
RUN_ARGS = ("run", "--suite", "spatial", "--backbone", "digest-cam", "--plugin", "tests.throughput_plugins",
            "--tasks", "0", "--episodes", "2", "--guard", "identity", "--max-steps", "24", "--no-progress")
_CACHE: dict[str, tuple[Path, list[dict]]] = {}


def run(out: Path, *extra: str) -> list[dict]:
    """Run the reference command into `out` (plus `extra` flags); the records as comparable dicts."""
    done = run_cli(*RUN_ARGS, "--out", str(out), *extra)
    assert done.returncode == 0, done.stderr[-3000:]
    return comparable(out)


def comparable(out: Path) -> list[dict]:
    return [r.comparable() for r in read_records(out / "records.jsonl")]


def reference() -> tuple[Path, list[dict]]:
    """The one-worker local run (cached for the session)."""
    if "ref" not in _CACHE:
        out = Path(tempfile.mkdtemp(prefix="rcrm-throughput-")) / "one-worker"
        _CACHE["ref"] = (out, run(out, "--workers", "1"))
    return _CACHE["ref"]
