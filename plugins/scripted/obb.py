"""Oriented boxes and a vectorised separating-axis test, for clearance checks between the hand and the scene.

Obstacles are stacked as arrays (centres N x 3, rotations N x 3 x 3, half sizes N x 3) so one call tests a
gripper box against every obstacle at once. `separation` returns, per obstacle, the largest gap along the 15
separating axes of two boxes: positive means apart by at least that much (a lower bound on their distance),
negative means overlapping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OBBs:
    """N oriented boxes: `rot[i]` columns are box i's axes in the world frame."""

    center: np.ndarray  # (N, 3)
    rot: np.ndarray  # (N, 3, 3)
    half: np.ndarray  # (N, 3)
    owner: tuple[str, ...]  # which scene object each box belongs to

    def __len__(self) -> int:
        return int(self.center.shape[0])

    @staticmethod
    def empty() -> "OBBs":
        return OBBs(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), ())

    @staticmethod
    def concat(parts: list["OBBs"]) -> "OBBs":
        parts = [p for p in parts if len(p)]
        if not parts:
            return OBBs.empty()
        return OBBs(
            np.concatenate([p.center for p in parts]),
            np.concatenate([p.rot for p in parts]),
            np.concatenate([p.half for p in parts]),
            tuple(o for p in parts for o in p.owner),
        )

    def select(self, mask: np.ndarray) -> "OBBs":
        idx = np.flatnonzero(mask)
        return OBBs(self.center[idx], self.rot[idx], self.half[idx], tuple(self.owner[i] for i in idx))

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """World-aligned bounds of each box: (lo, hi), each (N, 3)."""
        ext = np.einsum("nij,nj->ni", np.abs(self.rot), self.half)
        return self.center - ext, self.center + ext


def separation(center: np.ndarray, rot: np.ndarray, half: np.ndarray, boxes: OBBs) -> np.ndarray:
    """Per box in `boxes`: the largest separating gap between it and the box (center, rot, half)."""
    if len(boxes) == 0:
        return np.zeros(0)
    a_axes = np.broadcast_to(rot.T, (len(boxes), 3, 3))  # rows: A's axes
    b_axes = np.transpose(boxes.rot, (0, 2, 1))  # rows: B's axes
    cross = np.cross(a_axes[:, :, None, :], b_axes[:, None, :, :]).reshape(len(boxes), 9, 3)
    axes = np.concatenate([a_axes, b_axes, cross], axis=1)  # (N, 15, 3)
    norms = np.linalg.norm(axes, axis=2, keepdims=True)
    valid = norms[..., 0] > 1e-6
    axes = axes / np.where(norms > 1e-6, norms, 1.0)
    d = boxes.center - center  # (N, 3)
    dist = np.abs(np.einsum("nkj,nj->nk", axes, d))
    ra = np.abs(axes @ rot) @ half
    rb = np.einsum("nki,ni->nk", np.abs(np.einsum("nkj,nji->nki", axes, boxes.rot)), boxes.half)
    gap = np.where(valid, dist - ra - rb, -np.inf)
    return gap.max(axis=1)
