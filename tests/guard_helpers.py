"""The guard tests' stand-ins, shared by several test modules: a small kinematic arm (`FakeArm`), clean and
burst-corrupted chunks, a driver that runs a guard over an episode of them, and a calibration recorded by the
guard's own `record` variant (`calibration_file`, a fixture)."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.plugins.rcrm import RcrmGuard
from harness.plugins.rcrm.calibration import KIND, SCHEMA_VERSION
from harness.plugins.rcrm.channels import neural_inputs
from harness.plugins.rcrm.features import History, compute
from harness.plugins.rcrm.params import RcrmParams
from harness.interfaces.params import parse_params
from harness.infra.rng import keyed_generator


START = np.array([-0.21, 0.0, 1.17])


def ctx(init: int = 0, task: int = 0) -> EpisodeContext:
    return EpisodeContext("libero_spatial", task, "task", init, 0, "guarded", 160)


class FakeArm:
    """A kinematic stand-in for the robot: the end effector follows 80% of each commanded delta."""

    def __init__(self) -> None:
        self.eef = START.copy()
        self.gap = 0.08
        self.step = 0

    def obs(self) -> Observation:
        proprio = np.r_[self.eef, 0.0, 0.0, 0.0, self.gap / 2, -self.gap / 2]
        return Observation(images={}, proprio=proprio, robot={"robot0_eef_pos": self.eef.copy()}, step=self.step)

    def apply(self, a: np.ndarray) -> None:
        self.eef = self.eef + 0.05 * 0.8 * np.clip(a[:3], -1, 1)
        self.gap = float(np.clip(self.gap + (-0.01 if a[6] > 0 else 0.01), 0.01, 0.08))
        self.step += 1


def smooth(arm: FakeArm, ep: int, number: int = 0) -> np.ndarray:
    """A clean, deterministic backbone with a little jitter: reach towards a per-episode goal, close at step 48."""
    goal = START + np.array([0.05 + 0.01 * (ep % 5), 0.02 * (ep % 3) - 0.02, -0.15])
    delta = np.clip((goal - arm.eef) / 0.05 * 0.3, -0.6, 0.6)
    jitter = keyed_generator("clean", ep, arm.step).normal(0, 0.01, size=(8, 6))
    chunk = np.zeros((8, 7))
    chunk[:, :3] = delta + jitter[:, :3]
    chunk[:, 3:6] = jitter[:, 3:]
    chunk[:, 6] = 1.0 if arm.step >= 48 else -1.0
    return chunk


def burst(chunk: np.ndarray, key: tuple, p: float = 0.3) -> np.ndarray:
    """Replace actions with random in-bounds ones (the `action-burst` fault), keyed like a stressor."""
    g = keyed_generator("burst", *key)
    out = chunk.copy()
    hit = g.random(len(out)) < p
    out[hit, :6] = g.uniform(-1, 1, size=(int(hit.sum()), 6))
    return out


def drive(guard, chunk_fn, requery_fn=None, *, ep: int = 0, steps: int = 160, task: int = 0):
    """The official loop in miniature: query when the queue is empty, before_execute and observe every action."""
    guard.reset("pick it up", ctx(ep, task))
    arm = FakeArm()
    executed = []
    calls: Counter[int] = Counter()
    while arm.step < steps:
        obs = arm.obs()
        step = arm.step
        chunk = chunk_fn(arm, ep)
        number = 0

        def requery() -> np.ndarray:
            nonlocal number
            number += 1
            calls[step] += 1
            return (requery_fn or chunk_fn)(arm, ep, number) if requery_fn else chunk_fn(arm, ep)

        out = guard.review(chunk, obs, requery)
        for a in out:
            if arm.step >= steps:
                break
            a = guard.before_execute(np.asarray(a), arm.obs())
            arm.apply(a)
            executed.append(np.asarray(a, dtype=float))
            guard.observe(a, arm.obs())
    return guard.report(), np.array(executed), calls


def make_guard(**opts) -> RcrmGuard:
    params = parse_params(RcrmParams, {k: str(v) for k, v in opts.items()}, owner="rcrm")
    return RcrmGuard(params)


@pytest.fixture(scope="module")
def calibration_file(tmp_path_factory) -> str:
    """A calibration document recorded by the guard's own `record` variant on 12 clean synthetic episodes."""
    episodes = []
    for ep in range(100, 112):
        g = make_guard(variant="record")
        g.load(None)
        rep, _, _ = drive(g, smooth, ep=ep)
        episodes.append({"task_id": 0, "init_index": ep, "success": True, "chunks": rep["calibration"]["chunks"]})
    doc = {"type": KIND, "schema_version": SCHEMA_VERSION, "suite": "libero_spatial", "backbone": "smooth",
           "episodes": episodes}
    path = tmp_path_factory.mktemp("calib") / "calibration.json"
    path.write_text(json.dumps(doc))
    return str(path)


def calibrated(path: str, **opts) -> RcrmGuard:
    g = make_guard(**opts)
    g.load(path)
    return g


def _training_set(n_eps: int, start: int):
    """Per-action features of clean and burst-corrupted chunks along clean trajectories; label 1 = corrupted."""
    xs, ys = [], []
    for ep in range(start, start + n_eps):
        arm, hist = FakeArm(), History()
        while arm.step < 96:
            clean = smooth(arm, ep)
            g = keyed_generator("train", ep, arm.step)
            hit = g.random(8) < 0.3
            bad = clean.copy()
            bad[hit, :6] = g.uniform(-1, 1, size=(int(hit.sum()), 6))
            for chunk, label in ((clean, np.zeros(8)), (bad, hit.astype(float))):
                f = compute(chunk, hist, arm.obs().proprio, None, 0.5, 8)
                xs.append(neural_inputs(f))
                ys.append(label)
            for a in clean:
                arm.apply(a)
                hist.push(a)
    return np.vstack(xs), np.concatenate(ys)
