"""Plumbing shared by the built-in action stressors: per-step keyed draws, number-0 history, in-bounds delivery.

Why per *step* and not per chunk: the realisation for the action delivered for policy step s by a query with number
n is a function of (episode, stressor, s, n) only. Both arms of a pair then see the same corruption at step s even
when a guard executes part of a chunk and the loop's next query starts at another step than in the unguarded arm;
a guard's re-query (n = 1, 2, ...) draws a fresh realisation for the same steps.

Stateful stressors (a delay line, "hold the last action") read and write a history of the *loop's own* queries
(number 0) only: a re-query sees that history but leaves it untouched, so a guard that re-queries and then keeps
the original chunk leaves the next chunks exactly as they would have been without the re-query.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.backbone import DUMMY_ACTION
from harness.interfaces.policy import Query
from harness.interfaces.stressor import ActionStressor

LOW, HIGH = -1.0, 1.0
ARM_AXES = (0, 1, 2, 3, 4, 5)
GRIPPER = 6


def deliver(original: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Clip what a stressor changed to the robot's bounds; values it left alone pass as they came (so a backbone's
    own out-of-bounds action still fails the episode, as it would without stress)."""
    changed = out != original
    return np.where(changed, np.clip(out, LOW, HIGH), original)


class StepActionStressor(ActionStressor):
    """An action stressor that transforms one action at a time, given the step it is delivered for.

    Subclasses implement `draw(rng)` (the fixed-layout random numbers of one (step, number); drawn once and
    memoised for the episode, so lookbacks are cheap) and `transform(action, step, number, lookup)`, where
    `lookup(step)` returns the action already delivered for an earlier step (this chunk first, then the number-0
    history, then the LIBERO dummy action before step 0).
    """

    history_of = "delivered"  # or "proposed": which stream `lookup` reads (a delay line reads proposals)

    def reset_state(self) -> None:
        self._draws: dict[tuple[int, int], Any] = {}
        self._history: dict[int, np.ndarray] = {}

    def draws(self, step: int, number: int) -> Any:
        key = (step, number)
        cached = self._draws.get(key)
        if cached is None:
            cached = self._draws[key] = self.draw(self.rng(step, number))
        return cached

    def draw(self, rng: np.random.Generator) -> Any:
        return None

    def transform(self, action: np.ndarray, step: int, number: int, lookup) -> np.ndarray:
        raise NotImplementedError

    def is_identity(self) -> bool:
        """True when the parameters make this stressor a no-op (severity 0): then nothing is drawn or changed."""
        return False

    def action(self, chunk: np.ndarray, rng: np.random.Generator, query: Query) -> np.ndarray:
        if self.is_identity():
            return chunk
        start, number = query.step, query.number
        local: dict[int, np.ndarray] = {}
        source = np.asarray(chunk, dtype=np.float64)
        out = np.array(source, copy=True)

        def lookup(step: int) -> np.ndarray:
            if step in local:
                return local[step]
            if step in self._history:
                return self._history[step]
            return DUMMY_ACTION

        for i in range(len(out)):
            step = start + i
            if self.history_of == "proposed":
                local[step] = source[i]
            out[i] = self.transform(out[i].copy(), step, number, lookup)
            if self.history_of == "delivered":
                local[step] = out[i]
        if number == 0:
            self._history.update(local)
        return deliver(source, out)

    def tally(self, event: str, number: int, step: int | None = None) -> None:
        """`note` with re-queries counted apart: `corrupted` is what the loop's own queries (`number` 0) got,
        `corrupted@requery` what a guard's extra queries got. Faults that touch every action (noise, bias) are
        counted without their steps, which would only repeat every step."""
        self.note(event if number == 0 else f"{event}@requery", step)
