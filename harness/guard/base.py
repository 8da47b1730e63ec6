"""The guard interface and the layer that puts a guard on top of the policy stack.

A guard sees the chunk as the action channel delivered it, the observation, and the episode's history; it is never
told which stressor runs (its inputs are the same objects whatever the stress). It returns the chunk to execute,
may ask for extra chunks through `requery` (each a fresh draw of the stressed channel), and may replace a single
action just before it is executed.

    class Identity(Guard):
        name = "identity"
        version = "1.0"
        summary = "passes every action through"

        def review(self, chunk, obs, requery):
            return chunk
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from harness.backbone import EpisodeContext, Observation
from harness.params import NoParams
from harness.policy import Layer, Query, ReportingLayer, as_chunk

Requery = Callable[[], np.ndarray]


class Guard(abc.ABC):
    """Base class of guard plugins."""

    name: ClassVar[str]
    version: ClassVar[str]
    summary: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams
    # True when the guard reads simulator state a real robot lacks (a snapshot used as a model); records say so.
    privileged: ClassVar[bool] = False
    # True when `load` reads the `--calibration` file; `run` refuses `--calibration` for a guard that does not.
    uses_calibration: ClassVar[bool] = False

    def __init__(self, params: Any) -> None:
        self.params = params

    @classmethod
    def calibration_episodes(cls, calibration_path: str) -> set[str]:
        """The scenes the calibration file was fitted on (`harness.init_source.init_key` strings), so a run that
        evaluates on them can say so; empty when the guard cannot tell."""
        return set()

    @classmethod
    def audit(cls, report: dict[str, Any], params: Any) -> list[str] | None:
        """Problems with one episode's decisions against the guard's own stated rules (`rcrm-harness audit`);
        [] when every decision holds, None when this guard keeps no decision records it could be audited on."""
        return None

    def load(self, calibration_path: str | None) -> None:
        """Once per worker; `calibration_path` is the file from `rcrm-harness calibrate`, or None."""

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        """Start an episode (the instruction as given to the backbone)."""

    @abc.abstractmethod
    def review(self, chunk: np.ndarray, obs: Observation, requery: Requery) -> np.ndarray:
        """Return the chunk to execute. `requery()` returns a further chunk for the same observation."""

    def before_execute(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        """Last look at one action before `env.step`; `obs` has no images on steps nobody renders."""
        return action

    def observe(self, action: np.ndarray, obs: Observation) -> None:
        """The action that was executed and the observation it led to."""

    def report(self) -> dict[str, Any]:
        """Episode summary for the record: interventions, extra queries, added latency, decision records."""
        return {}

    def describe(self) -> dict[str, Any]:
        return {}


class GuardLayer(ReportingLayer):
    """Puts a guard on the stack. The guard gets the observation a real verifier could have: with `privileged`
    stripped, even when the backbone reads the simulator (the scripted expert), unless the guard itself declares
    `privileged = True` (and the records say so). The layers inside still get the full observation."""

    kind = "guard"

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

    def label(self) -> str:
        return f"Guard {self.guard.name}"
