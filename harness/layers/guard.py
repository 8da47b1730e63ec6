"""The layer that puts a guard on top of the policy stack: what the guard is shown, its re-queries, its report."""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.interfaces.guard import Guard
from harness.interfaces.policy import EpisodeReports, Layer, Query, ReportingLayer, as_chunk


class GuardLayer(ReportingLayer):
    """Puts a guard on the stack. The guard gets the observation a real verifier could have: with `privileged`
    stripped, even when the backbone reads the simulator (the scripted expert), unless the guard itself declares
    `privileged = True` (and the records say so). The layers inside still get the full observation."""

    kind = "guard"
    watches_steps = True

    def __init__(self, inner: Layer, guard: Guard) -> None:
        super().__init__(inner)
        self.guard = guard
        self.extra_queries = 0

    def _view(self, obs: Observation) -> Observation:
        if self.guard.privileged or obs.privileged is None:
            return obs
        return obs.replace(privileged=None)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.extra_queries = 0
        super().reset(instruction, context)
        given = self.layers()[-1]
        if self.guard.privileged:
            self.guard.attach_backbone(given.backbone)
        self.guard.reset(getattr(given, "instruction_given", instruction), context)

    def act(self, obs: Observation, query: Query) -> np.ndarray:
        chunk = super().act(obs, query)
        number = query.number

        def requery() -> np.ndarray:
            nonlocal number
            number += 1
            self.extra_queries += 1
            return super(GuardLayer, self).act(obs, Query(query.step, number))

        return as_chunk(self.guard.review(chunk, self._view(obs), requery), f"guard {self.guard.name}")

    def before_execute(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        action = super().before_execute(action, obs)
        return np.asarray(self.guard.before_execute(action, self._view(obs)), dtype=np.float64)

    def observe(self, action: np.ndarray, obs: Observation) -> None:
        super().observe(action, obs)
        self.guard.observe(action, self._view(obs))

    def report(self) -> dict[str, Any]:
        out = {"name": self.guard.name, "version": self.guard.version, "privileged": self.guard.privileged}
        out.update(self.guard.report())
        out.setdefault("extra_queries", self.extra_queries)
        return out

    def add_report(self, reports: EpisodeReports) -> None:
        try:
            reports.guard = self.report()
        except Exception as exc:  # noqa: BLE001 - a report that fails must not cost the episode its record
            reports.guard = {"name": self.guard.name, "report_error": f"{type(exc).__name__}: {exc}"}

    def label(self) -> str:
        return f"Guard {self.guard.name}"
