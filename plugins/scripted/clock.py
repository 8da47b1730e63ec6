"""How long a skill has been in its current phase, in the unit its phase timers were tuned in."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PhaseClock:
    """Time in the current phase, in chunks of 8 steps (the chunk the skills' timers were tuned at). Each query adds
    the share of such a chunk it executes (`pace` = chunk size / 8), so a phase lasts as many steps at any chunk size;
    at 8 the time is a whole number of queries, as the timers always counted."""

    pace: float = 1.0
    time: float = 0.0

    def tick(self) -> None:
        self.time += self.pace

    def reset(self) -> None:
        self.time = 0.0
