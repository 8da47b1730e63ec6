"""The 8-D proprio vector every published LIBERO checkpoint was trained on."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np


def quat_xyzw_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a unit quaternion in robosuite's (x, y, z, w) order.

    This is the convention LIBERO's datasets (and so OFT and LeRobot checkpoints) were built with: w is clipped to
    [-1, 1], the angle is 2*acos(w) in [0, 2*pi], and no antipodal flip is applied (a quaternion with w < 0 gives an
    angle above pi rather than the equivalent smaller rotation). Canonicalising here would feed checkpoints states
    they never saw.
    """
    q = np.asarray(quat, dtype=np.float64)
    w = min(max(float(q[3]), -1.0), 1.0)
    den = math.sqrt(1.0 - w * w)
    if math.isclose(den, 0.0):
        return np.zeros(3)
    return q[:3] * 2.0 * math.acos(w) / den


def proprio_from_robot(robot: Mapping[str, np.ndarray]) -> np.ndarray:
    """eef position (3) + axis-angle of eef quaternion (3) + gripper qpos (2)."""
    return np.concatenate(
        [
            np.asarray(robot["robot0_eef_pos"], dtype=np.float64),
            quat_xyzw_to_axis_angle(robot["robot0_eef_quat"]),
            np.asarray(robot["robot0_gripper_qpos"], dtype=np.float64),
        ]
    )
