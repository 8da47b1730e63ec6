"""Repair candidates and the cost budget (`C_max`).

Three ways to turn a suspicious chunk into a better one, cheapest first:
- `project`: the nearest chunk that passes the rules, changing only what a rule objects to: non-finite axes become
  0 (no motion), axes are clipped to [-1, 1], an invalid or reversed gripper command takes the sign of the command
  before it, and the part of a translation that leads further out of the workspace is removed;
- `plan`: keep the consistent part of the backbone's own plan: actions whose own score is unusual are replaced by
  the median of the chunk's other actions (gripper by their majority), then projected;
- `vote`: re-query the backbone (each re-query is a fresh draw of the action channel) and take the per-axis median
  of all samples, the gripper by majority sign (robust to a corrupted minority of samples).

Whatever a repair proposes passes `admissible` before it is scored: a median of out-of-bounds samples, or a raw
re-query sample, is itself out of bounds, and the guard must never emit what it exists to prevent.
"""

from __future__ import annotations

import warnings
from collections import Counter

import numpy as np

from harness.plugins.rcrm.features import POS_SCALE, ChunkFeatures, History, Workspace


def admissible(chunk: np.ndarray, prev_grip: float, gripper_min: float) -> np.ndarray:
    """The chunk with every action executable: arm axes finite (else 0, no motion) and clipped to [-1, 1]; a
    gripper command that is not finite, zero or weaker than `gripper_min` takes the command before it
    (`prev_grip`, then the chunk's own), and is clipped to [-1, 1]."""
    a = np.array(chunk, dtype=np.float64).reshape(-1, 7)
    a[:, :6] = np.where(np.isfinite(a[:, :6]), np.clip(a[:, :6], -1.0, 1.0), 0.0)
    prev = 1.0 if prev_grip > 0 else -1.0
    for i in range(len(a)):
        g = a[i, 6]
        if not is_gripper_command(g, gripper_min):
            a[i, 6] = prev
        else:
            a[i, 6] = min(1.0, max(-1.0, g))
            prev = 1.0 if g > 0 else -1.0
    return a


def is_gripper_command(g: float, gripper_min: float) -> bool:
    return bool(np.isfinite(g) and g != 0 and abs(g) >= gripper_min)


def is_admissible(chunk: np.ndarray, gripper_min: float) -> bool:
    """Every action finite, inside [-1, 1], with a gripper command robosuite reads as open or close."""
    a = np.asarray(chunk, dtype=np.float64).reshape(-1, 7)
    return bool(np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
                and all(is_gripper_command(g, gripper_min) for g in a[:, 6]))


def project(f: ChunkFeatures, hist: History, workspace: Workspace | None, gripper_min: float, dwell: int,
            eef: np.ndarray) -> np.ndarray:
    a = f.actions.copy()  # non-finite entries are already 0
    np.clip(a, -1.0, 1.0, out=a)
    # The reversal rule's own verdict (it knows the calibrated dwell and whether late switches are plausible).
    bad = (f.rule[:, 4] > 0) | (np.abs(a[:, 6]) < gripper_min) | ~f.finite
    prev = hist.grip
    for i in range(len(a)):
        if bad[i]:
            a[i, 6] = prev
        else:
            prev = 1.0 if a[i, 6] > 0 else -1.0
    if workspace is not None:
        pos = np.asarray(eef, dtype=np.float64)
        for i in range(len(a)):
            if workspace.outward(pos, (pos + POS_SCALE * a[i, :3])[None, :])[0] > 0:
                a[i, :3] = workspace.stop_outward(pos, POS_SCALE * a[i, :3]) / POS_SCALE
    return a


def plan_fallback(f: ChunkFeatures, suspicious: np.ndarray) -> np.ndarray | None:
    """Replace the suspicious actions by the robust centre of the others; None when there is nothing to keep."""
    keep = ~suspicious
    if suspicious.sum() == 0 or keep.sum() == 0:
        return None
    a = f.actions.copy()
    centre = np.median(a[keep, :6], axis=0)
    signs = np.where(a[keep, 6] > 0, 1.0, -1.0)
    grip = 1.0 if signs.sum() > 0 else -1.0 if signs.sum() < 0 else float(signs[-1])
    a[suspicious, :6] = centre
    a[suspicious, 6] = grip
    return a


def vote(samples: list[np.ndarray]) -> np.ndarray:
    """Per-axis median of the arm commands, majority sign of the gripper, over the samples of the most common
    length (a channel that drops actions can shorten a sample); non-finite entries do not vote."""
    lengths = Counter(len(s) for s in samples)
    k = max(lengths.items(), key=lambda kv: (kv[1], kv[0]))[0]
    stack = np.stack([np.asarray(s, dtype=np.float64) for s in samples if len(s) == k])
    arm = np.where(np.isfinite(stack[:, :, :6]), stack[:, :, :6], np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column: handled on the next line
        med = np.nanmedian(arm, axis=0)
    med = np.where(np.isfinite(med), med, 0.0)
    g = stack[:, :, 6]
    votes = np.where(np.isfinite(g), np.sign(g), 0.0).sum(axis=0)
    first = np.where(np.isfinite(stack[0, :, 6]) & (stack[0, :, 6] != 0), np.sign(stack[0, :, 6]), -1.0)
    grip = np.where(votes > 0, 1.0, np.where(votes < 0, -1.0, first))
    return np.hstack([med, grip[:, None]])


class Budget:
    """Extra backbone queries per step and per episode, and added wall time per episode (0 = no time cap)."""

    def __init__(self, per_step: int, per_episode: int, latency_s: float) -> None:
        self.per_step = per_step
        self.per_episode = per_episode
        self.latency_s = latency_s
        self.used = 0
        self.used_at: Counter[int] = Counter()
        self.latency = 0.0
        self.refused = 0

    def available(self, step: int) -> int:
        if self.latency_s > 0 and self.latency >= self.latency_s:
            return 0
        return max(0, min(self.per_step - self.used_at[step], self.per_episode - self.used))

    def spend(self, step: int, n: int) -> None:
        if n > self.available(step):
            raise RuntimeError(f"repair budget exceeded at step {step}: {n} > {self.available(step)}")
        self.used += n
        self.used_at[step] += n
