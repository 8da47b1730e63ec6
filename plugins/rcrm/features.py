"""Per-action features of a chunk: the raw material of the rule and heuristic channels.

Everything here is a pure function of the chunk, the episode's history (executed actions) and the observation at
the query, so a calibration file that stores these features can replay the reward center offline under any
variant or weighting (see `calibration.py`).

Rule features are violation magnitudes (0 = the check passes):
- `nonfinite`: 1 when any axis is NaN or infinite;
- `bounds`: total excess of the axes over [-1, 1] (over [-1 - tol, 1 + tol] per axis, where the clean calibration
  saw this backbone overshoot by tol: a policy that regresses its gripper onto +-1 commands 1.03 on clean chunks,
  robosuite clips it as it clips 1.0, and a rule that fires on every clean chunk says nothing);
- `gripper_invalid`: how far |gripper| falls short of `gripper_min` (robosuite only reads its sign; a command near
  0 is ambiguous);
- `workspace`: metres by which the commanded end-effector target leaves the workspace box (and goes further out
  than the hand already is);
- `reversal`: 1 for a gripper command in a short run of the opposite sign that the chunk undoes within
  `dwell` steps (open-close-open), an implausible reversal for a gripper that needs ~8 steps to travel; and, for a
  backbone whose clean chunks never switch the gripper late in a chunk (the calibration knows), the trailing run
  after such a switch.

Heuristic features compare an action with the backbone's own recent behaviour (0 = perfectly consistent), per arm
axis, because a backbone's axes live on very different scales (a scripted expert's rotation commands are ~0.01
while its translations saturate at 1):
- `dev<j>`: distance of axis j from the median of the rest of its chunk;
- `jerk<j>`: change of axis j from the previous action (the last executed one for the first action of a chunk);
- `magnitude`: how far the arm command's norm is from the running mean norm of the last executed actions;
- `late_switch`: 1 on a gripper switch in the chunk's last `dwell - 1` actions (a flip the chunk does not undo
  looks like this, and so does a real switch at the end of a chunk: the heuristic only weighs it).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

RULES = ("nonfinite", "bounds", "gripper_invalid", "workspace", "reversal")
HEURISTICS = tuple(f"dev{j}" for j in range(6)) + tuple(f"jerk{j}" for j in range(6)) + ("magnitude", "late_switch")
# OSC_POSE maps an action of 1 to 5 cm (translation) and 0.5 rad (rotation) per step (robosuite osc_pose.json).
POS_SCALE = 0.05
ROT_SCALE = 0.5
OPEN_GAP = 0.06  # finger gap (m) above which the Panda gripper counts as open (open ~0.08, closed empty ~0.008)
RECENT = 8


@dataclass
class History:
    """The episode so far, as the guard saw it executed."""

    last: np.ndarray | None = None
    grip: float = -1.0  # the wait steps command an open gripper
    since_switch: int = 1000
    recent_norms: deque = field(default_factory=lambda: deque(maxlen=RECENT))
    steps: int = 0

    def push(self, action: np.ndarray) -> None:
        a = np.asarray(action, dtype=np.float64)
        s = _sign(a[6], self.grip)
        if s != self.grip:
            self.grip, self.since_switch = s, 0
        self.since_switch += 1
        self.recent_norms.append(float(np.linalg.norm(a[:6])))
        self.last = a.copy()
        self.steps += 1


@dataclass(frozen=True)
class Workspace:
    lo: np.ndarray
    hi: np.ndarray

    def excess(self, target: np.ndarray) -> np.ndarray:
        """Metres outside the box for each row of `target` (n, 3)."""
        below = np.maximum(self.lo - target, 0.0)
        above = np.maximum(target - self.hi, 0.0)
        return np.linalg.norm(below + above, axis=-1)

    def outward(self, eef: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Metres by which each target (n, 3) goes beyond the box *and* beyond where the hand already is: an arm
        that is outside may stay there or come back, it may not go further out."""
        eef = np.asarray(eef, dtype=np.float64)[None, :]
        over = np.maximum(target - np.maximum(self.hi, eef), 0.0)
        under = np.maximum(np.minimum(self.lo, eef) - target, 0.0)
        return np.linalg.norm(over + under, axis=-1)

    def stop_outward(self, eef: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """The commanded translation (metres) with the part that leads further out of the box removed."""
        eef = np.asarray(eef, dtype=np.float64)
        hi = np.maximum(self.hi, eef)
        lo = np.minimum(self.lo, eef)
        return np.minimum(np.maximum(eef + delta, lo), hi) - eef

    @staticmethod
    def around(eef: np.ndarray) -> "Workspace":
        """The built-in box when no calibration says better: generous around the start pose (LIBERO's tables
        are ~0.27 m below it), so only a target far outside anything a task needs trips it."""
        eef = np.asarray(eef, dtype=np.float64)
        return Workspace(eef + np.array([-0.5, -0.6, -0.36]), eef + np.array([0.6, 0.6, 0.4]))

    def as_dict(self) -> dict:
        return {"lo": [round(float(x), 4) for x in self.lo], "hi": [round(float(x), 4) for x in self.hi]}


@dataclass
class ChunkFeatures:
    actions: np.ndarray  # (k, 7), non-finite entries replaced by 0
    finite: np.ndarray  # (k,) bool
    rule: np.ndarray  # (k, len(RULES))
    heur: np.ndarray  # (k, len(HEURISTICS))
    proprio: np.ndarray  # (8,)
    targets: np.ndarray  # (k, 3) commanded end-effector targets


def _sign(g: float, fallback: float) -> float:
    if not np.isfinite(g) or g == 0.0:
        return fallback
    return 1.0 if g > 0 else -1.0


def sanitize(chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array(chunk, dtype=np.float64, copy=True)
    finite = np.all(np.isfinite(a), axis=1)
    a[~np.isfinite(a)] = 0.0
    return a, finite


def targets_of(actions: np.ndarray, eef: np.ndarray) -> np.ndarray:
    """The OSC goal each action sets, taken from `eef` (the position at the query): the arm covers only part of
    each commanded delta, so summing the deltas of a chunk would overshoot wildly; the exact goal is checked again
    against the actual position just before each action runs."""
    steps = np.clip(actions[:, :3], -1.0, 1.0) * POS_SCALE
    return np.asarray(eef, dtype=np.float64)[None, :] + steps


def next_states(actions: np.ndarray, proprio: np.ndarray) -> np.ndarray:
    """A first-order estimate of the proprio after each action (input of a value model V(s'))."""
    a = np.clip(actions, -1.0, 1.0)
    out = np.repeat(np.asarray(proprio, dtype=np.float64)[None, :], len(a), axis=0)
    out[:, :3] += np.cumsum(a[:, :3] * POS_SCALE, axis=0)
    out[:, 3:6] += np.cumsum(a[:, 3:6] * ROT_SCALE, axis=0)
    return out


def gripper_signs(actions: np.ndarray, start: float) -> np.ndarray:
    out = np.empty(len(actions))
    prev = start
    for i, g in enumerate(actions[:, 6]):
        prev = _sign(float(g), prev)
        out[i] = prev
    return out


def same_gripper(a: np.ndarray, b: np.ndarray, start: float) -> bool:
    """Whether two chunks command the gripper alike: same length, same sign at every action (a command that is
    not finite or zero keeps the sign before it, as robosuite reads it)."""
    a, b = sanitize(a)[0], sanitize(b)[0]
    return len(a) == len(b) and bool(np.array_equal(gripper_signs(a, start), gripper_signs(b, start)))


def switch_to(actions: np.ndarray, start: float) -> float | None:
    """The gripper sign a chunk ends on when it is not `start` (the chunk switches the gripper), else None."""
    a = sanitize(actions)[0]
    if len(a) == 0:
        return None
    end = float(gripper_signs(a, start)[-1])
    return end if end != start else None


def reversal_mask(signs: np.ndarray, start: float, dwell: int) -> np.ndarray:
    """True for commands in a run shorter than `dwell` whose neighbours on both sides have the other sign.
    The left neighbour of the chunk's first run is the last executed command. When the right neighbour is the
    chunk's last run and shorter than the run itself (close, open x6, close x2), it is the last run that may be the
    corruption (a real release followed by a flip), so the rule stays silent and leaves the case to the heuristics
    and a re-query.

    The shortest implausible run is the corruption, so runs are judged shortest first, each flagged one then read
    as its neighbours' sign (they merge): in (open | close x6, open, close) the single open step is the flip, and
    the six closing steps it splits are the backbone's grasp, not a reversal (judging every short run at once
    flagged them too, and projecting them onto the rule kept the gripper open against the backbone's command)."""
    k = len(signs)
    mask = np.zeros(k, dtype=bool)
    if dwell <= 1 or k == 0:
        return mask
    seq = np.concatenate([[start], signs]).astype(np.float64)
    while True:
        runs = _runs(seq)
        found: list[tuple[int, int, int]] = []  # (length, first index in seq, run index)
        for r in range(1, len(runs) - 1):
            first, length, sign = runs[r]
            right_open = r + 1 == len(runs) - 1
            if right_open and runs[r + 1][1] < length:
                continue
            if length < dwell and runs[r - 1][2] == runs[r + 1][2] != sign:
                found.append((length, first, r))
        if not found:
            return mask
        length, first, r = min(found)
        mask[first - 1 : first - 1 + length] = True
        seq[first : first + length] = runs[r - 1][2]


def _runs(seq: np.ndarray) -> list[tuple[int, int, float]]:
    """(first index, length, sign) of each run of equal signs."""
    runs: list[tuple[int, int, float]] = []
    i = 0
    while i < len(seq):
        j = i
        while j + 1 < len(seq) and seq[j + 1] == seq[i]:
            j += 1
        runs.append((i, j - i + 1, float(seq[i])))
        i = j + 1
    return runs


def late_switch_mask(signs: np.ndarray, start: float, dwell: int) -> np.ndarray:
    k = len(signs)
    mask = np.zeros(k, dtype=bool)
    if dwell <= 1:
        return mask
    seq = np.concatenate([[start], signs])
    for i in range(max(1, k - dwell + 2), k + 1):
        if seq[i] != seq[i - 1] and np.all(seq[i:] == seq[i]):
            mask[i - 1] = True
    return mask


def compute(
    chunk: np.ndarray,
    hist: History,
    proprio: np.ndarray,
    workspace: Workspace | None,
    gripper_min: float,
    dwell: int,
    strict_switch: bool = False,
    bounds_tol: np.ndarray | None = None,
) -> ChunkFeatures:
    """`strict_switch`: the calibration saw this backbone never switch its gripper late in a chunk, so such a
    switch also counts as an implausible reversal (a flip hitting the end of a chunk)."""
    actions, finite = sanitize(chunk)
    k = len(actions)
    raw = np.asarray(chunk, dtype=np.float64)
    rule = np.zeros((k, len(RULES)))
    rule[:, 0] = (~finite).astype(float)
    with np.errstate(invalid="ignore"):
        limit = 1.0 if bounds_tol is None else 1.0 + np.asarray(bounds_tol, dtype=np.float64)
        excess = np.where(np.isfinite(raw), np.maximum(np.abs(raw) - limit, 0.0), 0.0)
    rule[:, 1] = excess.sum(axis=1)
    g = actions[:, 6]
    rule[:, 2] = np.where(finite, np.maximum(gripper_min - np.abs(g), 0.0), 0.0)
    targets = targets_of(actions, proprio[:3])
    if workspace is not None:
        rule[:, 3] = workspace.outward(proprio[:3], targets)
    signs = gripper_signs(actions, hist.grip)
    reversal = reversal_mask(signs, hist.grip, dwell)
    if strict_switch:
        late = late_switch_mask(signs, hist.grip, dwell)
        for i in np.flatnonzero(late):
            reversal[i:] = True  # the whole trailing run that follows the late switch
    rule[:, 4] = reversal.astype(float)
    heur = heuristics(actions, hist, signs, dwell)
    heur[~finite] = 0.0
    return ChunkFeatures(actions, finite, rule, heur, np.asarray(proprio, dtype=np.float64), targets)


def heuristics(actions: np.ndarray, hist: History, signs: np.ndarray, dwell: int) -> np.ndarray:
    k = len(actions)
    arm = actions[:, :6]
    heur = np.zeros((k, len(HEURISTICS)))
    prev = hist.last[:6] if hist.last is not None else None
    for i in range(k):
        others = np.delete(arm, i, axis=0)
        if len(others) >= 2:
            heur[i, 0:6] = np.abs(arm[i] - np.median(others, axis=0))
        elif prev is not None:
            heur[i, 0:6] = np.abs(arm[i] - prev)
    before = np.vstack([prev[None, :] if prev is not None else arm[:1], arm[:-1]])
    heur[:, 6:12] = np.abs(arm - before)
    if hist.recent_norms:
        heur[:, 12] = np.abs(np.linalg.norm(arm, axis=1) - float(np.mean(hist.recent_norms)))
    heur[:, 13] = late_switch_mask(signs, hist.grip, dwell).astype(float)
    return heur


def phase_of(proprio: np.ndarray) -> str:
    """The gripper phase read from the observation: finger gap from the two finger joints."""
    gap = float(proprio[6] - proprio[7])
    return "open" if gap >= OPEN_GAP else "closed"
