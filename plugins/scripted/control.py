"""Turns a Cartesian target into an open-loop chunk of OSC_POSE actions.

robosuite 1.4's OSC_POSE takes, each 20 Hz step, a position delta in the world frame (action 1.0 = 0.05 m) and a
rotation delta applied on the left of the current orientation (world frame, action 1.0 = 0.5 rad), and re-bases its
goal on the current pose every step. The arm then covers only part of each commanded delta. Measured on LIBERO
(constant action a on one axis, `/tmp` probes during development): the per-step displacement v follows
`v' = 0.5 v + 0.0066 a` metres (steady state 0.0132 m per step at a = 1), and rotation behaves alike with
~0.07 rad per unit action. A chunk is executed open loop, so each action is chosen against this model's prediction
of where the hand will be by then, which lets the hand slow down before the target instead of overshooting it.
The next query re-plans from the real state, so model error only costs accuracy within one chunk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

POS_ALPHA = 0.5  # per-step velocity carried over (measured)
POS_BETA = 0.0066  # metres of per-step velocity gained per unit action (measured)
ROT_ALPHA = 0.5
ROT_BETA = 0.07  # radians per step gained per unit rotation action (measured, approximately)
GRIPPER_OPEN = -1.0
GRIPPER_CLOSE = 1.0

# The grip site's frame with the gripper pointing straight down, fingers along world y (LIBERO's home pose).
# The fingers close along the site's local x axis; its z axis points out of the palm.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class Target:
    """Where the hand should go: grip-site position, yaw of the downward gripper, gripper command, speed cap."""

    pos: np.ndarray
    yaw: float
    gripper: float
    vmax: float = 0.0125  # metres per step (the arm tops out near 0.013 at full action)
    gain: float = 0.35  # fraction of the remaining error to close per step
    accel: float | None = None  # cap on the change of per-step velocity (m/step^2); None = as fast as the arm goes
    rot: np.ndarray | None = None  # full grip-site orientation, overriding `yaw` (a hand held sideways)


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def down_orientation(yaw: float) -> np.ndarray:
    """The downward gripper turned by `yaw` about world z. Finger axis in world: (-sin yaw, cos yaw, 0)."""
    return rot_z(yaw) @ R_DOWN


def sideways_orientation(direction: np.ndarray, pitch: float = 0.0, across: bool = False) -> np.ndarray:
    """The gripper pointing along horizontal `direction`, tipped down by `pitch`; the fingers close in the vertical
    plane through `direction`, or horizontally across it when `across` (the palm's long side square to it)."""
    h = np.array([direction[0], direction[1], 0.0])
    h /= max(float(np.linalg.norm(h)), 1e-9)
    c, s = math.cos(pitch), math.sin(pitch)
    z = c * h + np.array([0.0, 0.0, -s])
    x = np.array([-h[1], h[0], 0.0]) if across else s * h + np.array([0.0, 0.0, c])
    return np.stack([x, np.cross(z, x), z], axis=1)


def yaw_of(mat: np.ndarray) -> float:
    """Yaw of a (roughly) downward gripper: the heading of its finger axis (local x) less 90 degrees."""
    return wrap(math.atan2(mat[1, 0], mat[0, 0]) - math.pi / 2)


def yaw_for_finger_axis(angle: float, current_yaw: float) -> float:
    """The gripper yaw that puts the fingers along `angle` (mod pi), chosen nearest the current yaw."""
    base = angle - math.pi / 2
    k = round((current_yaw - base) / math.pi)
    return wrap(base + k * math.pi)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def rotvec(mat: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (angle in [0, pi])."""
    cos = max(-1.0, min(1.0, (np.trace(mat) - 1.0) / 2.0))
    angle = math.acos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([mat[2, 1] - mat[1, 2], mat[0, 2] - mat[2, 0], mat[1, 0] - mat[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-9:  # angle ~ pi: take the axis from the symmetric part
        w, v = np.linalg.eigh((mat + mat.T) / 2.0)
        axis = v[:, int(np.argmax(w))]
        return axis * angle
    return axis / n * angle


def chunk(
    pos: np.ndarray,
    vel: np.ndarray,
    mat: np.ndarray,
    angvel: np.ndarray,
    target: Target,
    n: int,
    rot_vmax: float = 0.12,
) -> np.ndarray:
    """`n` actions driving the hand from (pos, vel, mat) towards `target`, planned against the motion model."""
    out = np.zeros((n, 7))
    p = np.array(pos, dtype=np.float64)
    v = np.array(vel, dtype=np.float64)
    w = np.array(angvel, dtype=np.float64)
    goal_rot = down_orientation(target.yaw) if target.rot is None else target.rot
    err_rot = rotvec(goal_rot @ np.asarray(mat).T)
    for i in range(n):
        vd = (target.pos - p) * target.gain
        speed = float(np.linalg.norm(vd))
        if speed > target.vmax:
            vd *= target.vmax / speed
        if target.accel is not None:
            dv = vd - v
            n_dv = float(np.linalg.norm(dv))
            if n_dv > target.accel:
                vd = v + dv * (target.accel / n_dv)
        a = np.clip((vd - POS_ALPHA * v) / POS_BETA, -1.0, 1.0)
        v = POS_ALPHA * v + POS_BETA * a
        p = p + v
        wd = err_rot * 0.4
        wn = float(np.linalg.norm(wd))
        if wn > rot_vmax:
            wd *= rot_vmax / wn
        r = np.clip((wd - ROT_ALPHA * w) / ROT_BETA, -1.0, 1.0)
        w = ROT_ALPHA * w + ROT_BETA * r
        err_rot = err_rot - w
        out[i, :3] = a
        out[i, 3:6] = r
        out[i, 6] = target.gripper
    return np.clip(np.nan_to_num(out, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
