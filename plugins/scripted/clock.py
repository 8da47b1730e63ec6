"""Where a skill is: its phase, how long it has been in it (in the unit its phase timers were tuned in), and every
phase it entered. The four skills (pick-and-place, drawer, door, knob) hold this state through `PhaseState`."""

from __future__ import annotations

from dataclasses import dataclass, field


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


@dataclass(kw_only=True)
class PhaseState:
    """The state every skill keeps: the current phase, the time in it, and the phases entered in order (what its
    status reports). A skill subclasses it and adds its own fields."""

    phase: str = "approach"
    clock: PhaseClock = field(default_factory=PhaseClock)  # time in the current phase
    history: list[str] = field(default_factory=list)

    def _set(self, phase: str) -> None:
        self.history.append(phase)
        self.phase = phase
        self.clock.reset()
