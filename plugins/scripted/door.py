"""Placeholder: hinged doors (microwave) are not handled yet."""
from __future__ import annotations
from dataclasses import dataclass
from plugins.scripted.goals import Subgoal
@dataclass
class Door:
    goal: Subgoal
    def target(self, scene):
        raise NotImplementedError(f"scripted: predicate {self.goal.predicate!r} on a hinged door not supported yet")
