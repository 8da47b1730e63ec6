"""Held-out metrics of `rcrm-harness rest` models on episodes of another run (e.g. official init states).

    python scripts/rest_heldout_metrics.py RUN_DIR MODEL_DIR [MODEL_DIR ...]

RUN_DIR must be a run with RCRM-Guard's `record` variant (its reports keep every query's inputs); its guarded
episodes are turned into transitions and labels exactly as `rest` does (`harness.plugins.rcrm.rest.collect`, `harness.plugins.rcrm.rest.labels`,
fresh context statistics), and each model folder's `neural.npz` / `value.npz` is scored on them with the metrics of
the model card (`harness.plugins.rcrm.rest.fitting`): Brier score of rho against the episode outcome (and the Brier score of the
held-out failure rate itself, the constant to beat), expected calibration error (10 bins), AUC, and V's pairwise
ranking accuracy within a context. One JSON line per model folder.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from harness.plugins.rcrm.mlp import load_model
from harness.results.records import read_records
from harness.plugins.rcrm.rest.collect import transitions_of
from harness.plugins.rcrm.rest.fitting import auc, brier, expected_calibration_error, pairwise_ranking_accuracy
from harness.plugins.rcrm.rest.labels import label
from harness.pipeline.plan import final_records


def main(argv: list[str]) -> int:
    run, models = Path(argv[0]), [Path(a) for a in argv[1:]]
    transitions, _ = transitions_of(final_records(read_records(run / "records.jsonl")), 0)
    rows = [r for r in label(transitions) if r.transition.features.size]
    x = np.stack([r.transition.features for r in rows])
    s = np.stack([r.transition.next_state for r in rows])
    fail = np.array([0.0 if r.transition.success else 1.0 for r in rows])
    lab = np.array([r.centered for r in rows])
    ctx = [r.transition.context for r in rows]
    episodes = sorted({r.transition.episode for r in rows})
    for folder in models:
        neural, value = load_model(str(folder / "neural.npz"), "neural"), load_model(str(folder / "value.npz"), "value")
        rho = neural(x)
        print(json.dumps({
            "models": str(folder), "run": str(run), "episodes": len(episodes), "transitions": len(rows),
            "failure_rate": float(fail.mean()), "rho_mean": float(rho.mean()),
            "brier": brier(rho, fail), "brier_constant_failure_rate": brier(np.full_like(fail, fail.mean()), fail),
            "ece": expected_calibration_error(rho, fail), "auc": auc(rho, fail),
            "value_ranking_accuracy": pairwise_ranking_accuracy(value(s), lab, ctx),
        }))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
