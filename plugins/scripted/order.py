"""Which goal atom to work on now: the first that does not hold, in the goal's order, with two exceptions that
the goal text leaves implicit.

- Putting something *in* a closed drawer or microwave first opens it (LIBERO-Goal's "open the top drawer and put the
  bowl inside" states only the `in`).
- Closing a drawer or door waits until everything still to be put *in* it is there (LIBERO-10's "put the bowl in
  the bottom drawer and close it" lists the `close` first).

Both are decided from the current state at every query, so an atom undone later is redone.
"""

from __future__ import annotations

from harness.plugins.scripted import articulation as art
from harness.plugins.scripted.goals import Subgoal
from harness.plugins.scripted.scene import Scene


def holds(scene: Scene, g: Subgoal) -> bool:
    atom = [g.predicate, g.obj] + ([g.target] if g.target is not None else [])
    return bool(scene.env._eval_predicate(atom))


def _door_of(scene: Scene, region: str) -> str | None:
    """The goal argument naming the drawer or door that closes over `region`, if any."""
    if not art.joint_names(scene, region):
        return None
    site = scene.env.object_sites_dict.get(region)
    if site is not None and getattr(site, "joints", None):
        return region  # a drawer region names its own slide
    return art.owner(scene, region)  # a microwave's heating region: the microwave itself


def current_goal(scene: Scene, goals: list[Subgoal]) -> Subgoal | None:
    pending = [g for g in goals if not holds(scene, g)]
    for g in pending:
        if g.predicate == "in" and g.target is not None:
            door = _door_of(scene, g.target)
            opened = Subgoal("open", door) if door is not None else None
            if opened is not None and not holds(scene, opened):
                return opened
        if g.predicate == "close":
            waits = any(
                p.predicate == "in" and p.target is not None and _door_of(scene, p.target) == g.obj for p in pending
            )
            if waits:
                continue
        return g
    return pending[0] if pending else None
