"""The `scripted` backbone: a privileged expert (reads simulator state, not a learned policy).

Modules, one job each: `goals` (BDDL goal -> subgoals), `order` (which subgoal now), `skills` (which skill for a
predicate), `scene` (geometry from MuJoCo), `articulation` (the joint behind a goal argument), `grasp` (grasp and
place poses), `reach` (getting the hand over and onto something), `control` (Cartesian target -> OSC_POSE chunk),
the skills `pickplace` (on/in), `drawer` (open/close a slide), `door` (close a hinge), `knob` (turnon/turnoff),
and `backbone` (the plugin class).
"""

from harness.plugins.scripted.backbone import Scripted

__all__ = ["Scripted"]
