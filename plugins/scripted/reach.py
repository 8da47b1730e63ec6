"""Getting the open hand to a pose above something and down onto it: the moves every articulation skill starts with.

`approach` climbs to a height that clears whatever lies under the path, crosses over, and comes down to the
pre-grasp pose; `descend` comes straight down from there. Both return `None` once the hand is where it was sent.
"""

from __future__ import annotations

import numpy as np

from harness.plugins.scripted.control import GRIPPER_OPEN, Target, rotvec, wrap, yaw_of
from harness.plugins.scripted.grasp import transit_height
from harness.plugins.scripted.scene import Scene

CLEAR = 0.085  # fingertips-to-obstacle margin while crossing over things (the fingers reach ~1 cm below the site)


def turned(scene: Scene, yaw: float, rot: np.ndarray | None, tol: float = 0.06) -> bool:
    """The hand is within `tol` radians of the downward hand at `yaw`, or of `rot` when given."""
    if rot is None:
        return abs(wrap(yaw - yaw_of(scene.eef_mat()))) < tol
    return float(np.linalg.norm(rotvec(rot @ scene.eef_mat().T))) < tol


def approach(scene: Scene, pre: np.ndarray, yaw: float, exclude: tuple[str, ...] = (), gripper: float = GRIPPER_OPEN,
             tol: float = 0.012, rot: np.ndarray | None = None, clear: tuple[float, ...] = (CLEAR,)) -> Target | None:
    """`clear`: the margins kept over whatever lies under the path while crossing, added in turn (pick-and-place
    keeps its carrying clearance and 5 cm more, so its sums stay what they always were)."""
    eef = scene.eef_pos()
    over = transit_height(scene, eef, pre, exclude=exclude, radius=0.05)
    for margin in clear:
        over = over + margin
    z_transit = max(pre[2], over)
    xy_err = float(np.linalg.norm(pre[:2] - eef[:2]))
    if xy_err < tol and abs(pre[2] - eef[2]) < 0.02 and turned(scene, yaw, rot):
        return None
    if xy_err > 0.03 and eef[2] < z_transit - 0.02:
        goal = np.array([eef[0], eef[1], z_transit])  # climb before crossing obstacles
    elif xy_err > 0.03:
        goal = np.array([pre[0], pre[1], z_transit])
    else:
        goal = pre
    return Target(goal, yaw, gripper, rot=rot)


def descend(scene: Scene, goal: np.ndarray, yaw: float, gripper: float = GRIPPER_OPEN, tol: float = 0.008,
            rot: np.ndarray | None = None) -> Target | None:
    eef = scene.eef_pos()
    err = goal - eef
    if float(np.linalg.norm(err)) < tol:
        return None
    xy_off = float(np.linalg.norm(err[:2]))
    # Hold height while off in xy so the fingers come down where they were meant to.
    aim = goal if xy_off < 0.008 else np.array([goal[0], goal[1], max(goal[2], eef[2] - 0.01)])
    return Target(aim, yaw, gripper, vmax=0.008, rot=rot)


def stalled(scene: Scene) -> bool:
    return float(np.linalg.norm(scene.eef_vel())) < 0.0005
