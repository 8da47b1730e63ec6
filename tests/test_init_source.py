"""Fresh seeded placements (`--init fresh:N`): parsed strictly, sampled by LIBERO's own reset, reproducible, never
an official init state, told apart from official indices in records and pair keys; calibration defaults to them,
and a run that evaluates on a calibration's own episodes is warned and its pairs marked. Real simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.commands.calibrate import DEFAULT_INITS
from harness.errors import UsageError
from harness.infra.init_source import FreshPlacement, init_key, parse_fresh, placement_seed, sample_states
from harness.results.records import read_records
from harness.suites.libero_reset import state_key
from tests.conftest import run_cli


def test_fresh_specs_parse_strictly():
    assert parse_fresh("fresh:100") == (100, 0)
    assert parse_fresh(" fresh:5@7 ") == (5, 7)
    for bad in ("fresh:", "fresh:-3", "fresh:2@", "fresh:a", "fresh:1-4"):
        with pytest.raises(UsageError, match="fresh:N"):
            parse_fresh(bad)
    with pytest.raises(UsageError, match="the count must be in 1..100000"):
        parse_fresh("fresh:0")
    assert init_key("libero_spatial", 3, "official", 4, None) == "libero_spatial|t3|i4"
    assert init_key("libero_spatial", 3, "fresh", 4, 0) == "libero_spatial|t3|f4@0"
    assert placement_seed("libero_spatial", 0, 0, 0) != placement_seed("libero_spatial", 0, 1, 0)
    assert placement_seed("libero_spatial", 0, 0, 0) != placement_seed("libero_spatial", 0, 0, 1)
    assert DEFAULT_INITS == "fresh:10"


def test_a_bad_fresh_spec_is_one_line_and_exit_2(tmp_path):
    proc = run_cli("--suite", "spatial", "--init", "fresh:ten", "--out", str(tmp_path / "x"))
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "fresh:N or fresh:N@SEED" in lines[0]
    assert not (tmp_path / "x").exists()


def test_fresh_placements_are_reproducible_new_scenes_whatever_ran_before(spatial_suite):
    official = {state_key(s) for s in spatial_suite.init_states(0)}
    seeds = [placement_seed(spatial_suite.name, 0, j, 0) for j in range(3)]
    env = spatial_suite.make_env(0)
    try:
        states = []
        for j, seed in enumerate(seeds):
            env.reset(FreshPlacement(j, seed), j)
            states.append(env.state())
        # another episode in between (an official state, the other arm): the placement is the same scene again
        env.reset(spatial_suite.init_states(0)[7], 7)
        env.reset(FreshPlacement(1, seeds[1]), 1)
        again = env.state()
    finally:
        env.close()
    fresh = spatial_suite.make_env(0)
    try:
        fresh.reset(FreshPlacement(1, seeds[1]), 1)
        in_a_new_env = fresh.state()
    finally:
        fresh.close()
    assert all(np.array_equal(a, b) for a, b in zip(sample_states(spatial_suite, 0, range(3)), states))
    keys = [state_key(s) for s in states]
    assert len(set(keys)) == 3 and not set(keys) & official
    assert np.array_equal(again, states[1]) and np.array_equal(in_a_new_env, states[1])
    # the objects really moved: object positions differ between placements, not only a digest
    assert np.abs(states[0] - states[1]).max() > 1e-3


def test_an_env_refuses_a_placement_that_equals_an_official_state(spatial_suite):
    from harness.suites.libero_env import LiberoTaskEnv

    seed = placement_seed(spatial_suite.name, 0, 0, 0)
    probe = spatial_suite.make_env(0)
    try:
        probe.reset(FreshPlacement(0, seed), 0)
        sampled = probe.state()
    finally:
        probe.close()
    # An env told that this very state is official (as if LIBERO had shipped it) must refuse it.
    env = LiberoTaskEnv(spatial_suite.bddl_file(0), official_states=np.stack([sampled]))
    try:
        with pytest.raises(RuntimeError, match="equals official init state 0"):
            env.reset(FreshPlacement(0, seed), 0)
    finally:
        env.close()


def test_calibrating_on_fresh_placements_and_the_overlap_warning(tmp_path):
    cal = tmp_path / "cal.json"
    proc = run_cli("calibrate", "--suite", "spatial", "--tasks", "0", "--init", "fresh:3", "--max-steps", "64",
                   "--workers", "0", "--no-progress", "--out", str(cal))
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(cal.read_text())
    assert doc["init_source"] == "fresh" and doc["init_seed"] == 0 and doc["inits"] == [0, 1, 2]
    calib_records = read_records(tmp_path / "cal.run" / "records.jsonl")
    assert {r.pair_key for r in calib_records} == {f"libero_spatial|t0|f{j}@0|s0|none" for j in range(3)}
    assert all(r.init_source == "fresh" and r.init_seed == 0 for r in calib_records)

    def run(out, init):
        p = run_cli("--suite", "spatial", "--tasks", "0", "--init", init, "--max-steps", "8", "--guard", "on",
                    "--calibration", str(cal), "--workers", "0", "--no-progress", "--out", str(out))
        assert p.returncode == 0, p.stderr[-2000:]
        return p.stderr, read_records(out / "records.jsonl")

    # Official init states 0-1: other scenes than fresh placements 0-1, so no warning and no mark.
    err, recs = run(tmp_path / "official", "0-1")
    assert "calibration was fitted on" not in err and not any(r.calibration_overlap for r in recs)
    assert {r.init_source for r in recs} == {"official"} and recs[0].pair_key.startswith("libero_spatial|t0|i0|")
    manifest = json.loads((tmp_path / "official" / "manifest.json").read_text())
    assert manifest["protocol"]["init_source"] == {"source": "official"}
    # Fresh placements 0-3 of the same seed: 0-2 are calibration episodes; warned before episode one.
    err, recs = run(tmp_path / "overlap", "fresh:4")
    warning = "3 of this run's 4 scenes are episodes the guard's calibration was fitted on"
    assert warning in err and err.index(warning) < err.index("stress none:")
    marked = {(r.init_index, r.arm) for r in recs if r.calibration_overlap}
    assert marked == {(i, arm) for i in (0, 1, 2) for arm in ("unguarded", "guarded")}
    # Another seed: other scenes again.
    err, recs = run(tmp_path / "seed5", "fresh:2@5")
    assert "calibration was fitted on" not in err and not any(r.calibration_overlap for r in recs)
    assert recs[0].pair_key.startswith("libero_spatial|t0|f0@5|") and recs[0].init_seed == 5


def test_a_fresh_placement_draws_its_own_stress_realisation(tmp_path):
    """Stress draws are keyed by the scene: fresh placement 0 (of any seed) does not replay official init state 0's
    corruptions, so a policy or a ReST model trained on fresh placements never sees the evaluation's realisations."""

    def burst_steps(init: str, again: str = "") -> list[int]:
        out = tmp_path / (init.replace(":", "_").replace("@", "_") + again)
        p = run_cli("--suite", "spatial", "--tasks", "0", "--init", init, "--max-steps", "48", "--stress", "gripper-flip",
                    "--severity", "5", "--workers", "0", "--no-progress", "--out", str(out))
        assert p.returncode == 0, p.stderr[-2000:]
        (record,) = read_records(out / "records.jsonl")
        (stress,) = record.stress
        return sorted(s for steps in stress["event_steps"].values() for s in steps)

    official, fresh, other_seed = burst_steps("0"), burst_steps("fresh:1"), burst_steps("fresh:1@5")
    assert official and fresh and other_seed  # severity 5 flips the gripper several times in 48 steps
    assert len({tuple(official), tuple(fresh), tuple(other_seed)}) == 3
    assert burst_steps("fresh:1", again="-again") == fresh  # and each is reproducible
