"""A tiny LeRobot policy served to several clients: per-client sessions, batched forward passes that answer each
client as it would be answered alone, and served records equal to in-process ones."""

from __future__ import annotations

import numpy as np
import pytest

import lerobot  # noqa: F401
import torch  # noqa: F401

from harness.serving.batching import MicroBatcher
from harness.results.records import read_records
from tests.backbone_helpers import libero_observation
from tests.conftest import run_cli
from tests.lerobot_policies import save_policy
from tests.lerobot_policies import CONTEXT, loaded


@pytest.fixture(scope="module")
def act_folder(tmp_path_factory):
    return save_policy(tmp_path_factory.mktemp("lerobot") / "act", "act")


def test_act_batches_and_each_row_is_the_lone_answer(act_folder, spatial_suite):
    backbone = loaded(act_folder)
    assert backbone.max_batch > 1
    base = libero_observation(spatial_suite)
    # Four clients, four different observations (frames shifted, proprio nudged) and their own sessions.
    observations = [base.replace(images={c: np.roll(img, 7 * i, axis=1) for c, img in base.images.items()},
                                 proprio=base.proprio + 0.01 * i) for i in range(4)]
    sessions = [backbone.session() for _ in observations]
    for s in sessions:
        s.reset("put the black bowl on the plate", CONTEXT)
    lone = [s.act(o) for s, o in zip(sessions, observations)]
    assert all(s.policy is not backbone.policy for s in sessions)  # own action queues
    batcher = MicroBatcher(backbone, max_wait_s=0.5)
    try:
        futures = [batcher.query(s, o) for s, o in zip(sessions, observations)]
        answers = [f.result(timeout=120) for f in futures]
    finally:
        batcher.close()
    assert batcher.batches[0] > 1
    for alone, answer in zip(lone, answers):
        assert answer.chunk.shape == alone.shape == (20, 7)
        np.testing.assert_allclose(answer.chunk, alone, rtol=0, atol=1e-6)  # float32 rounding of batched kernels
    assert len({a.chunk.tobytes() for a in answers}) == 4


def test_a_policy_with_history_is_never_batched(tmp_path):
    diffusion = loaded(save_policy(tmp_path / "diffusion", "diffusion", n_obs_steps=2))
    assert diffusion.max_batch == 1


def test_served_lerobot_records_equal_in_process(act_folder, tmp_path):
    common = ("run", "--suite", "spatial", "--tasks", "0", "--episodes", "2", "--max-steps", "40", "--backbone",
              "lerobot", "--backbone-opt", f"path={act_folder}", "--backbone-opt", "device=cpu", "--no-progress")
    env = {"HF_HUB_OFFLINE": "1"}
    alone = run_cli(*common, "--workers", "1", "--out", str(tmp_path / "alone"), env=env)
    assert alone.returncode == 0, alone.stderr[-3000:]
    shared = run_cli(*common, "--workers", "2", "--model-copies", "shared", "--out", str(tmp_path / "shared"), env=env)
    assert shared.returncode == 0, shared.stderr[-3000:]
    a = read_records(tmp_path / "alone" / "records.jsonl")
    s = read_records(tmp_path / "shared" / "records.jsonl")
    assert all(r.error is None for r in a + s) and len(a) == 2
    assert [r.comparable() for r in s] == [r.comparable() for r in a]
    assert all(len(r.backbone_report["round_trip_ms"]) == 2 for r in s)
