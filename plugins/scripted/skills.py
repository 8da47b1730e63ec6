"""Which skill reaches which goal predicate: the one table the backbone dispatches on."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from harness.plugins.scripted.control import Target
from harness.plugins.scripted import articulation as art
from harness.plugins.scripted.clock import PhaseClock
from harness.plugins.scripted.door import Door
from harness.plugins.scripted.drawer import Drawer
from harness.plugins.scripted.goals import Subgoal
from harness.plugins.scripted.knob import Knob
from harness.plugins.scripted.pickplace import PickPlace
from harness.plugins.scripted.scene import Scene
from harness.plugins.scripted.status import Status


class Skill(Protocol):
    def target(self, scene: Scene) -> tuple[Target, Status]: ...


def skill_for(goal: Subgoal, scene: Scene, goals: Sequence[Subgoal] = (), pace: float = 1.0,
              adopt_grasps: bool = False) -> Skill:
    """A fresh skill for `goal`, one of the task's `goals`. Open/close pick the skill by the joint behind the argument
    (a slide is a drawer, a hinge a door); turnon/turnoff are knobs. `pace` is the share of an 8-step chunk that one
    query executes (chunk size / 8): the skills' phase timers advance by it, so they measure steps, not queries.
    `adopt_grasps`: a pick skill carries on from a grasp it did not make (for a labeller of another controller)."""
    if goal.is_place:
        if goal.predicate == "in" and goal.target is not None and _behind_a_door(scene, goal.target):
            raise NotImplementedError(
                f"scripted: predicate 'in' not supported into {goal.target!r} (behind a hinged door: the hand points "
                "down and cannot lower an object into it)"
            )
        sharing = tuple(g.obj for g in goals if g.predicate == goal.predicate and g.target == goal.target and g != goal)
        return PickPlace(goal, sharing=sharing, clock=PhaseClock(pace), adopt_grasps=adopt_grasps)
    if goal.predicate in ("turnon", "turnoff"):
        return Knob(goal, clock=PhaseClock(pace))
    if art.joint(scene, goal.obj).kind == art.HINGE:
        return Door(goal, clock=PhaseClock(pace))
    return Drawer(goal, clock=PhaseClock(pace))


def _behind_a_door(scene: Scene, region: str) -> bool:
    """A region inside a fixture closed by a hinged door (the microwave's heating region)."""
    site = scene.env.object_sites_dict.get(region)
    if site is None or getattr(site, "joints", None):
        return False  # a drawer's region lists its own slide
    names = art.joint_names(scene, region)
    return bool(names) and art.joint(scene, region).kind == art.HINGE
