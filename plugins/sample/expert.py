"""The privileged label: what the scripted expert would do from the state the policy reached.

The labeller holds its own scripted expert at chunk size 1 and shows it every executed step's state (its skills'
phase clocks then run in steps, as the expert that recorded DART-style demonstrations at every step re-planned). At
a query it asks that expert for a chunk of T actions from this state: the same target, planned T steps ahead
against the expert's motion model. The expert reads the simulator, so the labeller needs the privileged view, and
whatever uses it is privileged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext, Observation


class ExpertLabeller:
    def __init__(self) -> None:
        from harness.plugins.scripted.backbone import Scripted, ScriptedParams

        self.expert = Scripted(ScriptedParams(chunk_size=1))
        self.expert.adopt_grasps = True  # the policy, not this expert, makes the grasps it labels
        self._seen_step: int | None = None
        self._label: tuple[int, int, np.ndarray | None] | None = None
        self.last_error: str | None = None

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.expert.reset(instruction, context)
        self._seen_step = None
        self._label = None
        self.last_error = None

    def label(self, obs: Observation, length: int) -> np.ndarray | None:
        """The expert's `length`-action chunk from this state, or None where it cannot plan (`last_error` says why).
        Asked twice at one step (a selector and the dump), it plans once."""
        if self._label is not None and self._label[:2] == (obs.step, length):
            return self._label[2]
        chunk = self._plan(obs, length)
        self._label = (obs.step, length, chunk)
        return chunk

    def advance(self, obs: Observation) -> None:
        """Show the expert a step it has not planned from yet, so its phase memory follows the executed path."""
        if self._seen_step != obs.step:
            self._plan(obs, 1)

    def _plan(self, obs: Observation, length: int) -> np.ndarray | None:
        self._seen_step = obs.step
        self.last_error = None
        try:
            chunk = np.asarray(self.expert.plan(obs, length), dtype=np.float64)
        except Exception as exc:  # noqa: BLE001 - a state the expert cannot plan from is data, said in the report
            self.last_error = f"{type(exc).__name__}: {exc}"[:300]
            return None
        if chunk.shape != (length, 7) or not np.all(np.isfinite(chunk)):
            self.last_error = f"expert returned shape {chunk.shape}, finite={bool(np.all(np.isfinite(chunk)))}"
            return None
        return chunk

    def status(self) -> dict[str, Any] | None:
        """The expert's own account of where it stands (goal atom, phase), for the decision record."""
        report = self.expert.episode_report()
        return None if report is None else {"subgoal": report.get("subgoal"), "phase": report.get("phase")}
