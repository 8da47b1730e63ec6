"""A/A: the same command twice gives the same records; an identity-guarded arm equals the unguarded arm."""

from __future__ import annotations

import json

from harness.results.records import read_records
from tests.conftest import run_cli

ARGS = ["--suite", "spatial", "--backbone", "random", "--tasks", "0", "--episodes", "2", "--max-steps", "24",
        "--guard", "identity", "--seed", "5", "--workers", "1", "--no-progress"]


def test_same_command_twice_gives_identical_records_and_identity_guard_is_a_no_op(tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    for out in (first, second):
        proc = run_cli(*ARGS, "--out", str(out))
        assert proc.returncode == 0, proc.stderr
    a, b = read_records(first / "records.jsonl"), read_records(second / "records.jsonl")
    assert len(a) == 4
    assert [r.comparable() for r in a] == [r.comparable() for r in b]
    # the random backbone really moved the arm, so equal digests are not trivially equal
    assert len({r.actions_digest for r in a}) == 2
    unguarded = {r.pair_key: r for r in a if r.arm == "unguarded"}
    guarded = {r.pair_key: r for r in a if r.arm == "guarded"}
    assert set(unguarded) == set(guarded)
    for key, u in unguarded.items():
        g = guarded[key]
        assert (g.success, g.steps, g.policy_queries, g.actions_digest) == (u.success, u.steps, u.policy_queries,
                                                                            u.actions_digest)
        assert g.guard == "identity" and u.guard is None
    manifest = json.loads((first / "manifest.json").read_text())
    assert manifest["protocol"]["seed"] == 5 and manifest["versions"]["mujoco"] == "3.3.2"


def test_another_seed_gives_other_random_actions(tmp_path):
    out = tmp_path / "c"
    proc = run_cli(*[a if a != "5" else "6" for a in ARGS], "--out", str(out), "--guard", "off")
    assert proc.returncode == 0, proc.stderr
    other = {r.init_index: r.actions_digest for r in read_records(out / "records.jsonl")}
    ref = tmp_path / "d"
    assert run_cli(*ARGS, "--out", str(ref), "--guard", "off").returncode == 0
    base = {r.init_index: r.actions_digest for r in read_records(ref / "records.jsonl")}
    assert all(other[i] != base[i] for i in base)
