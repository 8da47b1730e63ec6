"""Risk calibration on clean episodes: what a clean chunk's score looks like, so that a false alarm is a parameter.

A calibration file (JSON, written by `rcrm-harness calibrate`) stores the guard's *inputs* on clean episodes: for
every backbone query the step, the proprio at the query, the chunk as received and how many of its actions ran.
`fit()` replays those episodes through the guard's own feature and reward-center code under the guard's current
options (variant, weights, context key, models), so one file calibrates every ablation:

1. the workspace box: every clean commanded end-effector goal, plus `workspace_margin` on every side;
2. the gripper dwell: the longest (<= `gripper_dwell`) for which no clean chunk shows a reversal, and whether the
   backbone ever switches its gripper late in a chunk (if never, over >= 1000 actions, such a switch is a reversal);
3. heuristic scales: the 95th percentile of each heuristic feature (a 0/1 feature: 1 / its clean surprisal);
4. context priors: the clean mean raw total per context key (and per coarser key);
5. reference distributions: the centered chunk score (the worst action of a chunk) and the centered action score,
   each replayed with the same running centering the guard applies during an episode.

The risk of a chunk with centered score s is then read off the clean distribution: its conformal p-value
`p = (1 + #{clean <= s}) / (n + 1)` (with an exponential tail beyond the worst clean score), turned into a risk in
[0, 1] by `rho = min(1, log10(1/p) / risk_decades)`: 0 for a typical clean chunk, 1 for a chunk that a clean run
would produce less than once in 10^risk_decades. A chunk is flagged when p <= false_alarm, so on clean episodes
(exchangeable with the calibration ones) at most a `false_alarm` fraction of chunks is flagged.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import UsageError
from harness.infra.init_source import OFFICIAL, init_key
from harness.plugins.rcrm.centering import ContextCenter, coarser, context_key
from harness.plugins.rcrm.channels import BINARY, RewardCenter
from harness.plugins.rcrm.features import History, Workspace, compute, phase_of, reversal_mask, gripper_signs
from harness.plugins.rcrm.features import sanitize, targets_of

KIND = "rcrm-calibration"
SCHEMA_VERSION = 1
TAU_MIN = 0.5  # score units; the tail beyond the worst clean score never falls off faster than this
MIN_REFERENCE = 20  # fewer clean chunks than this cannot calibrate a 5% false-alarm rate
STRICT_MIN_ACTIONS = 1000


@dataclass
class Reference:
    """Sorted clean scores; `p_value(s)` is the conformal p-value of a new score s (low = unusual)."""

    values: np.ndarray
    tau: float

    @staticmethod
    def of(scores: list[float]) -> "Reference":
        v = np.sort(np.asarray(scores, dtype=np.float64))
        tail = v[: max(1, len(v) // 10)]
        tau = float(np.mean(tail - v[0])) if len(tail) > 1 else 0.0
        return Reference(v, max(tau, TAU_MIN))

    def p_value(self, s: float) -> float:
        n = len(self.values)
        if n == 0:
            return 1.0
        count = int(np.searchsorted(self.values, s, side="right"))
        if count > 0:
            return (1 + count) / (n + 1)
        return math.exp(-(self.values[0] - s) / self.tau) / (n + 1)

    def quantile(self, q: float) -> float:
        return float(np.quantile(self.values, q)) if len(self.values) else 0.0


def risk_of_p(p: float, decades: float) -> float:
    if p <= 0.0:
        return 1.0
    return float(min(1.0, max(0.0, math.log10(1.0 / p) / decades)))


@dataclass
class Fitted:
    """What the guard uses at run time; `calibrated=False` is the out-of-the-box state (rules only)."""

    calibrated: bool = False
    heur_scales: np.ndarray | None = None
    priors: dict[str, tuple[float, int]] = field(default_factory=dict)
    chunk_ref: Reference | None = None
    action_ref: Reference | None = None
    workspace: Workspace | None = None
    dwell: int = 4
    strict_switch: bool = False
    bounds_tol: np.ndarray | None = None  # per axis: how far past [-1, 1] clean chunks went (None: not at all)
    gripper_min: float | None = None  # the weakest clean gripper command, when weaker than the parameter's
    meta: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"calibrated": self.calibrated, "dwell": self.dwell, "strict_switch": self.strict_switch}
        if self.workspace is not None:
            out["workspace"] = self.workspace.as_dict()
        if self.bounds_tol is not None:
            out["bounds_tolerance"] = [round(float(x), 4) for x in self.bounds_tol]
        if self.gripper_min is not None:
            out["gripper_min"] = round(self.gripper_min, 4)
        if self.calibrated:
            out.update({k: self.meta[k] for k in ("digest", "suite", "backbone", "episodes", "chunks") if k in self.meta})
            assert self.chunk_ref is not None
            out["chunk_reference"] = {"n": len(self.chunk_ref.values), "q01": round(self.chunk_ref.quantile(0.01), 4),
                                      "q50": round(self.chunk_ref.quantile(0.5), 4), "tau": round(self.chunk_ref.tau, 4)}
            out["heuristic_scales"] = [round(float(x), 5) for x in self.heur_scales] if self.heur_scales is not None else None
        return out


# -- the file ------------------------------------------------------------------------------------------------------


def read(path: str | Path) -> dict[str, Any]:
    """Load and check a calibration file; a bad one is a UsageError naming the fix."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"--calibration {path}: no such file (write one with `rcrm-harness calibrate`)")
    try:
        raw = p.read_bytes()
        if p.suffix == ".gz":
            raw = gzip.decompress(raw)
        data = json.loads(raw.decode())
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"--calibration {path}: not a readable JSON file ({exc})") from None
    if not isinstance(data, dict) or data.get("type") != KIND:
        raise UsageError(f"--calibration {path}: not an RCRM-Guard calibration file (write one with `rcrm-harness calibrate`)")
    if data.get("schema_version") != SCHEMA_VERSION:
        raise UsageError(f"--calibration {path}: schema_version {data.get('schema_version')} is not {SCHEMA_VERSION}; recalibrate")
    episodes = data.get("episodes")
    if not isinstance(episodes, list) or not episodes:
        raise UsageError(f"--calibration {path}: holds no clean episodes; recalibrate")
    # Of the JSON text, so a gzipped copy (the shipped calibrations) has the digest of the file it was made from.
    data["digest"] = hashlib.blake2b(raw, digest_size=8).hexdigest()
    return data


def episodes_of(data: dict[str, Any]) -> set[str]:
    """The scenes a calibration was fitted on, as `harness.infra.init_source.init_key`s (files written before fresh
    placements existed calibrated on official init states)."""
    source = data.get("init_source", OFFICIAL)
    seed = data.get("init_seed")
    suite = str(data.get("suite", ""))
    return {init_key(suite, int(e["task_id"]), source, int(e["init_index"]), seed) for e in data.get("episodes", [])}


def collect(records: list[Any], meta: dict[str, Any]) -> dict[str, Any]:
    """A calibration document from the guarded records of a run made with `variant=record`."""
    episodes = []
    skipped = []
    for r in records:
        rep = r.guard_report or {}
        chunks = (rep.get("calibration") or {}).get("chunks")
        if r.error is not None or chunks is None:
            skipped.append({"task_id": r.task_id, "init_index": r.init_index,
                            "why": (r.error or {}).get("type", "no calibration rows")})
            continue
        episodes.append({"task_id": r.task_id, "init_index": r.init_index, "success": r.success, "steps": r.steps,
                         "chunks": chunks})
    doc = {"type": KIND, "schema_version": SCHEMA_VERSION, **meta, "episodes": episodes, "skipped": skipped}
    doc["stats"] = {
        "episodes": len(episodes),
        "successes": sum(e["success"] for e in episodes),
        "chunks": sum(len(e["chunks"]) for e in episodes),
    }
    return doc


# -- fitting -------------------------------------------------------------------------------------------------------


def _episode_features(episode: dict[str, Any], workspace: Workspace | None, gripper_min: float, dwell: int,
                      strict: bool = False, bounds_tol: np.ndarray | None = None):
    """Replay one clean episode through the feature code: (chunk dict, ChunkFeatures) per query."""
    hist = History()
    out = []
    for ch in episode["chunks"]:
        actions = np.asarray(ch["actions"], dtype=np.float64)
        proprio = np.asarray(ch["proprio"], dtype=np.float64)
        f = compute(actions, hist, proprio, workspace, gripper_min, dwell, strict, bounds_tol)
        out.append((ch, f))
        for a in actions[: int(ch["executed"])]:
            hist.push(a)
    return out


def _clean_dwell(episodes: list[dict[str, Any]], limit: int) -> int:
    """The longest dwell <= limit under which no clean chunk has a 'reversal' (the rule must stay silent)."""
    for d in range(limit, 1, -1):
        ok = True
        for ep in episodes:
            hist = History()
            for ch in ep["chunks"]:
                actions, _ = sanitize(np.asarray(ch["actions"], dtype=np.float64))
                if reversal_mask(gripper_signs(actions, hist.grip), hist.grip, d).any():
                    ok = False
                    break
                for a in actions[: int(ch["executed"])]:
                    hist.push(a)
            if not ok:
                break
        if ok:
            return d
    return 1


def _clean_overshoot(episodes: list[dict[str, Any]]) -> np.ndarray | None:
    """Per axis, the largest excess over [-1, 1] of any finite action in a clean chunk; None when there is none
    (the bounds rule then stays exact). As with the dwell, the rule must stay silent on clean data."""
    worst = np.zeros(7)
    for ep in episodes:
        for ch in ep["chunks"]:
            a = np.asarray(ch["actions"], dtype=np.float64)
            with np.errstate(invalid="ignore"):
                over = np.where(np.isfinite(a), np.abs(a) - 1.0, 0.0)
            worst = np.maximum(worst, over.max(axis=0, initial=0.0))
    return worst if (worst > 0).any() else None


def _clean_gripper_min(episodes: list[dict[str, Any]], gripper_min: float) -> float | None:
    """The weakest finite, non-zero gripper command of the clean chunks when it is weaker than `gripper_min`, else
    None. robosuite reads only the gripper's sign; a learned policy that regresses onto +-1 passes through small
    values when it switches (0.32 on the way to close), and holding the previous sign there opens a closing
    gripper for a step: the rule must stay silent on what the backbone does clean."""
    weakest = float("inf")
    for ep in episodes:
        for ch in ep["chunks"]:
            g = np.abs(np.asarray(ch["actions"], dtype=np.float64)[:, 6])
            g = g[np.isfinite(g) & (g > 0)]
            if g.size:
                weakest = min(weakest, float(g.min()))
    return weakest if weakest < gripper_min else None


def fit(data: dict[str, Any], params: Any, center: RewardCenter) -> Fitted:
    """Replay the clean episodes under `params` (and the reward center's channels) into a `Fitted` calibration.
    Sets `center.heur_scales`."""
    episodes = data["episodes"]
    dwell = _clean_dwell(episodes, params.gripper_dwell)
    targets = []
    for ep in episodes:
        for ch in ep["chunks"]:
            actions, _ = sanitize(np.asarray(ch["actions"], dtype=np.float64))
            n = int(ch["executed"])
            if n:
                targets.append(targets_of(actions, np.asarray(ch["proprio"][:3]))[:n])
    allt = np.vstack(targets)
    workspace = Workspace(allt.min(axis=0) - params.workspace_margin, allt.max(axis=0) + params.workspace_margin)

    tol = _clean_overshoot(episodes)
    clean_gmin = _clean_gripper_min(episodes, params.gripper_min)
    gmin = params.gripper_min if clean_gmin is None else clean_gmin
    replayed = [(ep, _episode_features(ep, workspace, gmin, dwell, False, tol)) for ep in episodes]
    heur = np.vstack([f.heur for _, chunks in replayed for _, f in chunks])
    late = int((heur[:, BINARY[0]] > 0).sum())
    # A backbone seen to never switch its gripper late in a chunk (over enough actions to say so) gets the strict
    # reversal rule; one that does switch late keeps only the heuristic evidence.
    strict = late == 0 and len(heur) >= STRICT_MIN_ACTIONS
    if strict:
        replayed = [(ep, _episode_features(ep, workspace, gmin, dwell, True, tol)) for ep in episodes]
    scales = np.quantile(heur, 0.95, axis=0)
    for j in BINARY:
        freq = (float((heur[:, j] > 0).sum()) + 1.0) / (len(heur) + 2.0)
        scales[j] = 1.0 / -math.log(freq)
    center.heur_scales = scales

    def key_of(ep: dict[str, Any], ch: dict[str, Any]) -> str:
        return context_key(params.context, int(ep["task_id"]), phase_of(np.asarray(ch["proprio"])), int(ch["step"]),
                           params.bucket)

    sums: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
    raws = []
    clean_rule_hits = 0
    for ep, chunks in replayed:
        ep_raw = []
        for ch, f in chunks:
            raw, _ = center.raw(f)
            ep_raw.append(raw)
            clean_rule_hits += int((f.rule[: int(ch["executed"])] > 1e-12).any(axis=1).sum())
            key = key_of(ep, ch)
            for r in raw[: int(ch["executed"])]:
                for k in coarser(key):
                    sums[k][0] += float(r)
                    sums[k][1] += 1
        raws.append(ep_raw)
    priors = {k: (s / n, int(n)) for k, (s, n) in sums.items() if n}

    chunk_scores: list[float] = []
    action_scores: list[float] = []
    enabled = params.variant != "no-center"
    for (ep, chunks), ep_raw in zip(replayed, raws):
        cc = ContextCenter(priors, params.prior_count, enabled)
        for (ch, f), raw in zip(chunks, ep_raw):
            key = key_of(ep, ch)
            mu = cc.center(key, 0.0).mean_before
            centered = raw - mu
            chunk_scores.append(float(centered.min()))
            action_scores.extend(float(x) for x in centered)
            for r in raw[: int(ch["executed"])]:
                cc.update(key, float(r))
    if len(chunk_scores) < MIN_REFERENCE:
        raise UsageError(
            f"calibration holds only {len(chunk_scores)} clean chunks (< {MIN_REFERENCE}); calibrate on more episodes"
        )
    meta = {
        "digest": data.get("digest"),
        "suite": data.get("suite"),
        "backbone": data.get("backbone"),
        "episodes": len(episodes),
        "chunks": len(chunk_scores),
        "clean_rule_hits": clean_rule_hits,
    }
    return Fitted(
        calibrated=True,
        heur_scales=center.heur_scales,
        priors=priors,
        chunk_ref=Reference.of(chunk_scores),
        action_ref=Reference.of(action_scores),
        workspace=workspace,
        dwell=dwell,
        strict_switch=strict,
        bounds_tol=tol,
        gripper_min=clean_gmin,
        meta=meta,
    )
