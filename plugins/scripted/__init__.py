"""The `scripted` backbone: a privileged expert (reads simulator state, not a learned policy).

Modules, one job each: `goals` (BDDL goal -> subgoals), `scene` (geometry from MuJoCo), `grasp` (grasp and place
poses), `control` (Cartesian target -> OSC_POSE chunk), `pickplace` (the pick-and-place phase machine),
`backbone` (the plugin class).
"""

from plugins.scripted.backbone import Scripted

__all__ = ["Scripted"]
