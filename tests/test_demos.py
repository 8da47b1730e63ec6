"""`rcrm-harness demos`: a real export of the scripted expert's episodes loads with LeRobot's dataset class, trains
with `lerobot-train`, and the trained policy runs through `--backbone lerobot` on the very pixels it was trained on."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from harness.demos.export import IMAGE_KEYS, METADATA_FILE
from harness.demos.recorder import DemoRecorder, demo_path, load_demo
from harness.infra.frames import check_resize, resize_frame
from harness.results.records import read_records
from harness.pipeline.plan import final_records
from harness.plugins.lerobot.policy import LeRobotParams, LeRobotPolicy
from tests.backbone_helpers import libero_observation
from tests.conftest import run_cli

OFFLINE = {"HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
SIZE = 64


def _records(run_dir: Path):
    return {(r.task_id, r.init_index): r for r in final_records(read_records(run_dir / "records.jsonl"))}


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """Two episodes of LIBERO-Spatial task 1 with a step budget between their lengths: one succeeds, one fails."""
    root = tmp_path_factory.mktemp("demos")
    plain = root / "plain"
    proc = run_cli("--suite", "spatial", "--tasks", "1", "--init", "0-1", "--workers", "1", "--no-progress",
                   "--out", str(plain))
    assert proc.returncode == 0, proc.stderr
    steps = {k: r.steps for k, r in _records(plain).items()}
    assert all(r.success for r in _records(plain).values()) and steps[(1, 0)] != steps[(1, 1)], steps
    budget = (steps[(1, 0)] + steps[(1, 1)]) // 2
    out = root / "ds"
    proc = run_cli("demos", "--suite", "spatial", "--tasks", "1", "--init", "0-1", "--max-steps", str(budget),
                   "--resize", str(SIZE), "--workers", "1", "--no-progress", "--out", str(out), env=OFFLINE)
    assert proc.returncode == 0, proc.stderr
    return {"out": out, "run": root / "ds.run", "plain": plain, "budget": budget, "steps": steps,
            "stderr": proc.stderr}


def test_export_loads_with_lerobot_with_the_right_features_and_frames(export):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("rcrm-harness/ds", root=export["out"])
    recs = _records(export["run"])
    kept = [k for k, r in recs.items() if r.success]
    left = [k for k, r in recs.items() if not r.success]
    assert len(kept) == 1 and len(left) == 1  # the budget splits them
    assert ds.num_episodes == 1 and ds.fps == 20
    assert len(ds) == recs[kept[0]].steps == export["steps"][kept[0]]
    for key in IMAGE_KEYS.values():
        assert tuple(ds.features[key]["shape"]) == (SIZE, SIZE, 3) and ds.features[key]["dtype"] == "image"
    assert tuple(ds.features["observation.state"]["shape"]) == (8,)
    assert tuple(ds.features["action"]["shape"]) == (7,)
    item = ds[len(ds) - 1]
    assert item["observation.images.image"].shape == (3, SIZE, SIZE)
    assert item["task"].startswith("pick up the black bowl")
    # the actions are the executed ones: the same trajectory as the plain (on-demand rendering) run
    demo = load_demo(demo_path(export["run"], "none", kept[0][0], kept[0][1], "unguarded"))
    assert np.allclose(torch.stack([ds[i]["action"] for i in range(len(ds))]).numpy(), demo["action"])
    # with no action stressor the demonstrator's own actions are the executed ones, step for step across its chunks
    assert np.array_equal(demo["intended"], demo["action"])
    assert recs[kept[0]].actions_digest == _records(export["plain"])[kept[0]].actions_digest
    # the stored pixels are the recorded ones (images are lossless)
    decoded = (item["observation.images.image2"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    assert np.array_equal(decoded, demo["frames"]["robot0_eye_in_hand"][-1])
    meta = json.loads((export["out"] / METADATA_FILE).read_text())
    assert meta["resize"] == SIZE and meta["backbone"] == "scripted" and meta["privileged_demonstrator"] is True
    assert meta["action_label"] == "executed"
    assert [(e["task"], e["init"]) for e in meta["kept"]] == kept
    assert [(e["task"], e["init"]) for e in meta["failed_left_out"]] == left
    assert "1 episodes" in export["stderr"] and "1 failed" in export["stderr"]


def test_lerobot_train_runs_on_the_export_and_the_policy_runs_in_the_harness(export, tmp_path):
    train = tmp_path / "train"
    cmd = [str(Path(sys.executable).with_name("lerobot-train")), "--dataset.repo_id=rcrm-harness/ds",
           f"--dataset.root={export['out']}", "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--policy.pretrained_backbone_weights=null", "--policy.dim_model=32", "--policy.n_heads=2",
           "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
           "--policy.chunk_size=8", "--policy.n_action_steps=8", "--steps=2", "--batch_size=2", f"--output_dir={train}",
           "--save_freq=2", "--log_freq=1", "--num_workers=0", "--wandb.enable=false", "--eval_freq=0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, **OFFLINE})
    assert proc.returncode == 0, proc.stderr[-3000:]
    model = train / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert config["input_features"]["observation.images.image"]["shape"] == [3, SIZE, SIZE]
    out = tmp_path / "eval"
    proc = run_cli("--suite", "spatial", "--tasks", "1", "--init", "2", "--max-steps", "16", "--workers", "0",
                   "--no-progress", "--backbone", "lerobot", "--backbone-opt", f"path={model}",
                   "--backbone-opt", f"resize={SIZE}", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    (rec,) = final_records(read_records(out / "records.jsonl"))
    assert rec.error is None and rec.steps == 16 and rec.backbone_queries == 2
    manifest = json.loads((out / "manifest.json").read_text())
    assert f'"resize": {SIZE}' in json.dumps(manifest)  # the adaptation is recorded


def test_intended_labels_are_the_demonstrators_actions_before_the_action_stressor(tmp_path, spatial_suite):
    """`--label intended` under `action-scale`@3 (translation and rotation x 0.65, gripper untouched): the executed
    actions are exactly the labels scaled, step for step; `--resume --label executed` re-exports the other label from
    the same episodes; an episode without intended actions is refused before the dataset is touched."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from harness.demos.export import action_labels, export

    out = tmp_path / "scaled"
    args = ("demos", "--suite", "spatial", "--tasks", "0", "--init", "fresh:1", "--max-steps", "30", "--keep-failed",
            "--stress", "action-scale", "--severity", "3", "--resize", str(SIZE), "--workers", "1", "--no-progress",
            "--out", str(out))
    proc = run_cli(*args, "--label", "intended", env=OFFLINE)
    assert proc.returncode == 0, proc.stderr
    (saved,) = (out.parent / "scaled.run" / "demos").glob("*.npz")
    demo = load_demo(saved)
    executed, intended = demo["action"], demo["intended"]
    assert len(executed) == 30 and not np.allclose(executed, intended)
    np.testing.assert_allclose(executed[:, :6], np.clip(intended[:, :6] * 0.65, -1, 1), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(executed[:, 6], intended[:, 6])

    def dataset_actions() -> np.ndarray:
        ds = LeRobotDataset("rcrm-harness/scaled", root=out)
        return torch.stack([ds[i]["action"] for i in range(len(ds))]).numpy()

    assert np.array_equal(dataset_actions(), intended)
    assert json.loads((out / METADATA_FILE).read_text())["action_label"] == "intended"
    proc = run_cli(*args, "--resume", "--label", "executed", env=OFFLINE)
    assert proc.returncode == 0, proc.stderr
    assert np.array_equal(dataset_actions(), executed)

    # A step with no intended action (a layer changed the chunk's length): refused, and the dataset stays as it was.
    recorder = DemoRecorder(saved, SIZE)
    obs = libero_observation(spatial_suite)
    recorder(obs, np.zeros(7), np.zeros(7))
    recorder(obs, np.zeros(7), None)
    recorder.save(success=True, instruction="x", meta={})
    assert np.array_equal(action_labels(saved, "executed"), np.zeros((2, 7)))
    records = list(final_records(read_records(out.parent / "scaled.run" / "records.jsonl")))
    with pytest.raises(ValueError, match="1 step.s. have no intended action"):
        export(records, out.parent / "scaled.run", out, size=SIZE, repo_id="rcrm-harness/scaled", keep_failed=True,
               label="intended")
    assert np.array_equal(dataset_actions(), executed)


def test_resize_at_export_equals_resize_at_evaluation(spatial_suite, tmp_path):
    """The frames a policy is trained on (export) are, pixel for pixel, those `--backbone lerobot resize=` feeds it."""
    obs = libero_observation(spatial_suite)
    recorder = DemoRecorder(tmp_path / "one.npz", SIZE)
    recorder(obs, np.zeros(7))
    recorder.save(success=True, instruction="x", meta={})
    exported = load_demo(tmp_path / "one.npz")["frames"]
    backbone = LeRobotPolicy(LeRobotParams(path=str(_tiny_act(tmp_path)), device="cpu", resize=SIZE))
    backbone.load()
    backbone.instruction = "x"
    batch = backbone.batch(obs)
    for camera, key in IMAGE_KEYS.items():
        fed = (batch[key][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        assert fed.shape == (SIZE, SIZE, 3) and np.array_equal(fed, exported[camera][0]), camera
        # another resampling (nearest, stride 4) gives other pixels: the equality above is a real check
        assert not np.array_equal(fed, obs.images[camera][::4, ::4])


def _tiny_act(tmp_path: Path) -> Path:
    from tests.lerobot_policies import save_policy

    return save_policy(tmp_path / "act", "act", size=SIZE)  # trained on SIZE x SIZE frames, as it is fed


def test_resize_is_area_mean_and_refuses_what_does_not_divide():
    img = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3)
    small = resize_frame(img, 2)
    assert small.shape == (2, 2, 3) and small.dtype == np.uint8
    assert small[0, 0, 0] == np.floor(np.mean(img[:2, :2, 0]) + 0.5)
    assert resize_frame(img, 0) is img
    with pytest.raises(ValueError, match="must divide"):
        check_resize(100)
    check_resize(128)


def test_demos_refuses_bad_input_in_one_line(tmp_path):
    proc = run_cli("demos", "--suite", "spatial", "--out", str(tmp_path / "x"), "--resize", "100", "--init", "0")
    assert proc.returncode == 2 and "must divide" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    (tmp_path / "exists").mkdir()
    proc = run_cli("demos", "--suite", "spatial", "--out", str(tmp_path / "exists"), "--init", "0")
    assert proc.returncode == 2 and "exists" in proc.stderr
