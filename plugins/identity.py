"""The identity guard: passes every action through. A guarded arm with it must equal the unguarded arm."""

from __future__ import annotations

import numpy as np

from harness.interfaces.backbone import Observation
from harness.interfaces.guard import Guard, Requery


class IdentityGuard(Guard):
    name = "identity"
    version = "1.0"
    summary = "passes every action through (A/A check of the pairing machinery)"

    def review(self, chunk: np.ndarray, obs: Observation, requery: Requery) -> np.ndarray:
        return chunk

    def report(self) -> dict:
        return {"interventions": 0, "extra_queries": 0, "added_latency_s": 0.0}
