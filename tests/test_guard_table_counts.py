"""The guard tables count a chunk's repair and a single action's repair apart: a biased channel makes the guard's
rule check before env.step repair action after action, and one total read as "interventions / reviewed chunks"
then claims more interventions than chunks (it showed 467 on 313 chunks for a learned policy under action-bias)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from tests.guard_helpers import FakeArm, calibrated, calibration_file, drive, smooth  # noqa: F401 - a fixture

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "guard_tables.py"


def _guard_tables():
    spec = importlib.util.spec_from_file_location("guard_tables", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _biased(bias: float):
    def chunk(arm: FakeArm, ep: int, number: int = 0) -> np.ndarray:
        out = smooth(arm, ep)
        out[:, 0] += bias  # a constant push along x: the arm leaves the calibrated workspace step by step
        return out
    return chunk


def test_chunks_changed_never_exceed_chunks_reviewed_and_single_action_repairs_are_counted_apart(calibration_file):
    tables = _guard_tables()
    reports = [drive(calibrated(calibration_file), _biased(bias), ep=3)[0] for bias in (0.0, 1.0)]
    counts = tables.guard_counts([{"arm": "guarded", "guard_report": rep} for rep in reports]
                                 + [{"arm": "unguarded", "guard_report": None}])
    total = sum(rep["interventions"] for rep in reports)
    biased = reports[1]
    assert biased["interventions"] > biased["reviewed"]  # the old column's reading: more interventions than chunks
    assert counts["step_repairs"] == sum(rep["interventions_by"].get("action", 0) for rep in reports) > 0
    assert counts["chunk_interventions"] + counts["step_repairs"] == counts["interventions"] == total
    assert 0 < counts["chunk_interventions"] <= counts["reviewed"]
    assert counts["episodes"] == 2 and counts["episodes_with_intervention"] == 1  # the clean episode: none
