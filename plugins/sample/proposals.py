"""Candidate chunks at a query, and how far apart they are.

Three sources, all keyed so that paired arms stay paired:
- `policy`: the delivered chunk and K-1 re-queries. A backbone that declares `stochastic` is called again for each
  (a fresh sample, one backbone call each); a deterministic one answers with its loop chunk, so only the stressed
  channels draw again (the spread then says how little there is to choose from).
- `perturb`: the delivered chunk and K-1 Gaussian perturbations of its arm axes (0-5), std `sigma`, clipped to
  [-1, 1]; no backbone call.
- `shift`: the delivered chunk and K-1 copies shifted by one offset each, N(0, sigma^2) on the arm axes and the
  same at every step of the chunk, clipped to [-1, 1]; no backbone call. Per-step noise of the same sigma steers a
  chunk by only sigma / sqrt(T) on average and makes it jitter; a shift steers it coherently (on the ACT policy
  trained here, nearest-to-expert choices among per-step perturbations at sigma 0.1 lowered clean success).
- `mix`: `samples` policy chunks, then K - `samples` perturbations around their mean, RoboMonkey's proposal
  distribution. The gripper of a perturbed candidate is the majority vote of the policy chunks at each step (with
  one chunk, its own gripper).
Every perturbation is drawn from a generator keyed by (run seed, suite, task, scene, step, candidate).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from harness.interfaces.backbone import EpisodeContext
from harness.infra.rng import keyed_generator

PROPOSALS = ("policy", "perturb", "shift", "mix")
ARM_AXES = slice(0, 6)
GRIPPER = 6


def majority_gripper(chunks: list[np.ndarray]) -> np.ndarray:
    """Per step, the gripper command most chunks give (closed where the sum of signs is positive, open where it is
    negative); a tie keeps the first chunk's command."""
    signs = np.sign(np.stack([c[:, GRIPPER] for c in chunks]))
    total = signs.sum(axis=0)
    first = chunks[0][:, GRIPPER]
    return np.where(total > 0, 1.0, np.where(total < 0, -1.0, first))


def perturbed(center: np.ndarray, gripper: np.ndarray, sigma: float, context: EpisodeContext, step: int,
              candidate: int, *, coherent: bool = False) -> np.ndarray:
    """One perturbation of `center` (T x 7): arm axes plus N(0, sigma^2), clipped to [-1, 1]; gripper `gripper`.
    `coherent`: one offset for the whole chunk (the `shift` proposal) instead of one per step."""
    rng = keyed_generator(context.seed, context.suite, context.task_id, context.scene,
                          "sample-shift" if coherent else "sample-perturb", step, candidate)
    out = np.array(center, dtype=np.float64)
    shape = (1, out.shape[1] - 1) if coherent else out[:, ARM_AXES].shape
    out[:, ARM_AXES] = np.clip(out[:, ARM_AXES] + rng.normal(0.0, sigma, size=shape), -1.0, 1.0)
    out[:, GRIPPER] = gripper
    return out


def propose(chunk: np.ndarray, requery: Callable[[], np.ndarray], *, kind: str, k: int, sigma: float,
            samples: int, context: EpisodeContext, step: int) -> np.ndarray:
    """K candidates (K x T x 7), candidate 0 the delivered `chunk`; T is the shortest candidate's length."""
    n_policy = {"policy": k, "perturb": 1, "shift": 1, "mix": min(samples, k)}[kind]
    chunks = [np.asarray(chunk, dtype=np.float64)]
    chunks += [np.asarray(requery(), dtype=np.float64) for _ in range(n_policy - 1)]
    length = min(len(c) for c in chunks)
    chunks = [c[:length] for c in chunks]
    if n_policy < k:
        center = np.mean(chunks, axis=0)
        gripper = majority_gripper(chunks)
        chunks += [perturbed(center, gripper, sigma, context, step, i, coherent=kind == "shift")
                   for i in range(n_policy, k)]
    return np.stack(chunks)


def spread(candidates: np.ndarray) -> dict[str, float | list[float]]:
    """How far apart the K candidates are: the mean over pairs of their distance (mean per-step 7-D L2), and per
    axis the std across candidates averaged over the chunk's steps."""
    k = len(candidates)
    if k < 2:
        return {"pairwise": 0.0, "axis_std": [0.0] * candidates.shape[2]}
    diff = candidates[:, None] - candidates[None, :]
    dist = np.linalg.norm(diff, axis=3).mean(axis=2)
    pairwise = float(dist[np.triu_indices(k, 1)].mean())
    axis_std = candidates.std(axis=0).mean(axis=0)
    return {"pairwise": pairwise, "axis_std": [float(x) for x in axis_std]}
