"""The task's BDDL goal, as the expert understands it: an ordered list of subgoals it knows how to reach.

LIBERO goals are conjunctions of atoms such as `['on', 'akita_black_bowl_1', 'plate_1']` or
`['in', 'alphabet_soup_1', 'basket_1_contain_region']`. Each atom becomes one `Subgoal`; the expert works on the
first one that does not hold yet, so a two-stage task is solved in goal order and an atom undone later is redone.
An atom with a predicate the expert has no skill for raises `NotImplementedError` naming it, so the episode is
recorded as an error instead of flailing for the whole budget.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

PLACE_PREDICATES = ("on", "in")
ARTICULATION_PREDICATES = ("open", "close", "turnon", "turnoff")
SUPPORTED = PLACE_PREDICATES + ARTICULATION_PREDICATES
# What `rcrm-harness list` says: a hinged door can be closed but not opened (`door.py`), nor anything put behind it.
SUPPORTED_NOTES = ("on", "in (not behind a hinged door)", "open (drawers)", "close (drawers, doors)", "turnon", "turnoff")


@dataclass(frozen=True)
class Subgoal:
    """One goal atom: `predicate(obj)` or `predicate(obj, target)`."""

    predicate: str
    obj: str
    target: str | None = None

    @property
    def is_place(self) -> bool:
        return self.predicate in PLACE_PREDICATES

    def __str__(self) -> str:
        args = self.obj if self.target is None else f"{self.obj}, {self.target}"
        return f"({self.predicate} {args})"


def parse_goal(goal_state: Sequence[Sequence[str]], supported: Sequence[str] = SUPPORTED) -> list[Subgoal]:
    """Subgoals of a BDDL goal, in order. Raises `NotImplementedError` on a predicate outside `supported`."""
    out: list[Subgoal] = []
    for atom in goal_state:
        if not atom:
            raise ValueError("scripted: empty goal atom")
        pred = str(atom[0]).lower()
        args = [str(a) for a in atom[1:]]
        if pred not in supported:
            raise NotImplementedError(f"scripted: predicate {pred!r} not supported (goal atom {list(atom)})")
        if pred in PLACE_PREDICATES:
            if len(args) != 2:
                raise ValueError(f"scripted: {pred!r} takes two arguments, got {list(atom)}")
            out.append(Subgoal(pred, args[0], args[1]))
        else:
            if len(args) != 1:
                raise ValueError(f"scripted: {pred!r} takes one argument, got {list(atom)}")
            out.append(Subgoal(pred, args[0]))
    if not out:
        raise ValueError("scripted: the task has an empty goal")
    return out
