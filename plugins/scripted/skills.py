"""Which skill reaches which goal predicate: the one table the backbone dispatches on."""

from __future__ import annotations

from typing import Protocol

from plugins.scripted.control import Target
from plugins.scripted import articulation as art
from plugins.scripted.door import Door
from plugins.scripted.drawer import Drawer
from plugins.scripted.goals import Subgoal
from plugins.scripted.knob import Knob
from plugins.scripted.pickplace import PickPlace
from plugins.scripted.scene import Scene
from plugins.scripted.status import Status


class Skill(Protocol):
    def target(self, scene: Scene) -> tuple[Target, Status]: ...


def skill_for(goal: Subgoal, scene: Scene) -> Skill:
    """A fresh skill for `goal`. Open/close pick the skill by the joint behind the argument (a slide is a drawer,
    a hinge a door); turnon/turnoff are knobs."""
    if goal.is_place:
        return PickPlace(goal)
    if goal.predicate in ("turnon", "turnoff"):
        return Knob(goal)
    if art.joint(scene, goal.obj).kind == art.HINGE:
        return Door(goal)
    return Drawer(goal)
