"""The Panda hand as three boxes, for asking "does the hand fit there?" before sending it.

Measured from robosuite's Panda gripper collision geoms in the grip-site frame, with the gripper fully open. In
the hand frame used here, x is the finger axis, z points from the fingertips up to the wrist, and the origin is the
grip site (between the pads, 9 mm above the fingertips).
"""

from __future__ import annotations

import math

import numpy as np

from harness.plugins.scripted.control import rot_z
from harness.plugins.scripted.obb import OBBs, separation

FINGER_OUTER = 0.065  # outer face of a fully open finger, from the grip site along the finger axis
FINGER_INNER = 0.039
FINGER_HALF_Y = 0.011
FINGER_BOTTOM = -0.010  # fingertips below the grip site
FINGER_TOP = 0.045
HAND = (np.array([0.002, 0.0, 0.077]), np.array([0.103, 0.033, 0.047]))  # palm: centre, half size
WRIST = (np.array([0.0, 0.0, 0.17]), np.array([0.05, 0.05, 0.05]))
OPEN_WIDTH = 0.078  # finger joint separation, fully open


def hand_rotation(yaw: float) -> np.ndarray:
    """World rotation of the hand frame for the downward gripper at `yaw` (finger axis = (-sin yaw, cos yaw))."""
    return rot_z(yaw + math.pi / 2)


def hand_boxes(width: float = OPEN_WIDTH) -> list[tuple[np.ndarray, np.ndarray]]:
    """(centre, half size) of the hand's boxes in the hand frame, fingers opened to joint separation `width`."""
    shift = 0.5 * (OPEN_WIDTH - width)
    fx = 0.5 * (FINGER_OUTER + FINGER_INNER) - shift
    fh = np.array([0.5 * (FINGER_OUTER - FINGER_INNER), FINGER_HALF_Y, 0.5 * (FINGER_TOP - FINGER_BOTTOM)])
    fz = 0.5 * (FINGER_TOP + FINGER_BOTTOM)
    return [(np.array([fx, 0.0, fz]), fh), (np.array([-fx, 0.0, fz]), fh), HAND, WRIST]


def clearance(
    pos: np.ndarray, yaw: float, obstacles: OBBs, sweep_up: float = 0.0, width: float = OPEN_WIDTH, parts: int = 4
) -> float:
    """Smallest gap between the hand at (pos, yaw), swept straight up by `sweep_up`, and any obstacle.

    `parts` limits the check to the first boxes (2 = fingers only, 3 = fingers and palm, 4 = with the wrist)."""
    if len(obstacles) == 0:
        return 1.0
    rot = hand_rotation(yaw)
    best = 1.0
    for centre, half in hand_boxes(width)[:parts]:
        c = centre + np.array([0.0, 0.0, 0.5 * sweep_up])
        h = half + np.array([0.0, 0.0, 0.5 * sweep_up])
        gap = separation(rot @ c + pos, rot, h, obstacles)
        best = min(best, float(gap.min()))
    return best


def near(obstacles: OBBs, point: np.ndarray, radius: float) -> OBBs:
    """The obstacles whose bounds come within `radius` of `point` horizontally (a cheap pre-filter)."""
    if len(obstacles) == 0:
        return obstacles
    lo, hi = obstacles.aabb()
    d = np.maximum(np.maximum(lo[:, :2] - point[:2], point[:2] - hi[:, :2]), 0.0)
    return obstacles.select(np.linalg.norm(d, axis=1) < radius)
