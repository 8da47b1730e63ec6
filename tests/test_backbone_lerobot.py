"""`lerobot`: small LeRobot policies (ACT, diffusion) built from their configs with random weights, saved with
`save_pretrained`, loaded through the plugin, compared with LeRobot's own LIBERO path, and run in real episodes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

# No skip when the lerobot extra is missing: the README's test command installs every extra (`./setup.sh --all`).
import lerobot  # noqa: E402,F401
import torch  # noqa: E402

from harness.interfaces.backbone import EpisodeContext  # noqa: E402
from harness.errors import UsageError  # noqa: E402
from harness.infra.checkpoint import folder_digest  # noqa: E402
from harness.plugins.lerobot.folder import inspect_folder  # noqa: E402
from harness.plugins.lerobot.policy import LeRobotParams, LeRobotPolicy  # noqa: E402
from tests.backbone_helpers import CAMERAS, libero_observation  # noqa: E402
from tests.conftest import run_cli  # noqa: E402
from tests.lerobot_policies import CONTEXT, IMAGE, WRIST, loaded, save_policy  # noqa: E402



@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    return {"act": save_policy(root / "act", "act"),
            "diffusion": save_policy(root / "diffusion", "diffusion", n_obs_steps=2),
            "act64": save_policy(root / "act64", "act", size=64)}


@pytest.fixture(scope="module")
def real_obs(spatial_suite):
    return libero_observation(spatial_suite)


# -- the folder, before anything loads ------------------------------------------------------------------------------
def test_a_missing_extra_is_one_line_naming_it():
    from harness.infra.checkpoint import missing_modules

    assert LeRobotPolicy.available() is None  # this environment has the extra
    line = missing_modules(("torch", "no_such_module_for_rcrm"), "lerobot")
    assert line == "no_such_module_for_rcrm missing; pip install 'rcrm-harness[lerobot]'"


def test_folder_problems_are_one_line_usage_errors(folders, tmp_path):
    with pytest.raises(UsageError, match="needs --backbone-opt path=DIR"):
        inspect_folder("", ())
    with pytest.raises(UsageError, match="no such folder"):
        inspect_folder(str(tmp_path / "nowhere"), ())
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in folders["act"].iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    (broken / "model.safetensors").write_bytes(b"not weights")
    with pytest.raises(UsageError, match="model.safetensors is not a safetensors file"):
        inspect_folder(str(broken), ())
    (broken / "model.safetensors").unlink()
    with pytest.raises(UsageError, match="missing model.safetensors"):
        inspect_folder(str(broken), ())
    with pytest.raises(UsageError, match="expected SOURCE:TARGET"):
        inspect_folder(str(folders["act"]), ("observation.images.image",))
    with pytest.raises(UsageError, match="at most 20 actions"):
        inspect_folder(str(folders["act"]), (), n_action_steps=21)
    # A policy trained under other camera names needs a rename, and the error says which.
    config = json.loads((folders["act"] / "config.json").read_text())
    config["input_features"]["observation.images.front"] = config["input_features"].pop(IMAGE)
    (broken / "config.json").write_text(json.dumps(config))
    (broken / "model.safetensors").write_bytes((folders["act"] / "model.safetensors").read_bytes())
    with pytest.raises(UsageError, match="rename=observation.images.image:observation.images.front"):
        inspect_folder(str(broken), ())
    plan = inspect_folder(str(broken), ("observation.images.image:observation.images.front",))
    assert plan.cameras == {"observation.images.front": "agentview", WRIST: "robot0_eye_in_hand"}
    config["input_features"]["observation.state"]["shape"] = [9]
    (broken / "config.json").write_text(json.dumps(config))
    with pytest.raises(UsageError, match="LIBERO's state is 8-D"):
        inspect_folder(str(broken), ("observation.images.image:observation.images.front",))


def test_cuda_without_a_gpu_is_refused_before_anything_is_written(folders, tmp_path):
    import torch

    from harness.cli import main

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU, so device=cuda is valid here; the refusal is for machines without one")
    out = tmp_path / "run"
    code = main(["--suite", "spatial", "--backbone", "lerobot", "--backbone-opt", f"path={folders['act']}",
                 "--backbone-opt", "device=cuda", "--tasks", "0", "--episodes", "1", "--out", str(out)])
    assert code == 2 and not out.exists()


def test_an_unloadable_folder_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text("{ this is not json")
    for name in ("model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        (bad / name).write_text("{}")
    result = run_cli("run", "--suite", "spatial", "--tasks", "0", "--episodes", "1", "--backbone", "lerobot",
                     "--backbone-opt", f"path={bad}", "--out", str(tmp_path / "run"), "--workers", "1")
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "config.json is not readable JSON" in lines[0] and not (tmp_path / "run").exists()


def test_a_policy_trained_on_other_frames_is_refused_or_resized_on_request(folders, tmp_path, real_obs):
    """A folder whose image features are 64x64 is not fed 256x256 frames without a word: one line and exit 2, or the
    explicit area-mean resize that the manifest records and the batch carries; a resize to another size is refused."""
    args = ("run", "--suite", "spatial", "--tasks", "0", "--episodes", "1", "--backbone", "lerobot",
            "--backbone-opt", f"path={folders['act64']}", "--backbone-opt", "device=cpu", "--max-steps", "4",
            "--workers", "0", "--no-progress")
    for extra, said in (((), "LIBERO renders 3x256x256"), (("--backbone-opt", "resize=128"), "resize=128 feeds 3x128x128")):
        refused = run_cli(*args, *extra, "--out", str(tmp_path / "refused"))
        lines = [line for line in refused.stderr.splitlines() if line.strip()]
        assert refused.returncode == 2 and len(lines) == 1, refused.stderr
        assert f"trained on observation.images.image frames of 3x64x64, {said}" in lines[0]
        assert "add --backbone-opt resize=64 to feed 64x64 area-mean frames" in lines[0]
        assert not (tmp_path / "refused").exists()
    out = tmp_path / "resized"
    resized = run_cli(*args, "--backbone-opt", "resize=64", "--out", str(out), env={"HF_HUB_OFFLINE": "1"})
    assert resized.returncode == 0, resized.stderr[-3000:]
    assert json.loads((out / "records.jsonl").read_text().splitlines()[0])["error"] is None
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["protocol"]["backbone_opts"]["resize"] == "64"  # part of what a comparison must match
    assert manifest["backbone"]["loaded"]["describe"]["image_adaptation"] == {
        IMAGE: "3x256x256 -> 3x64x64 (area mean)", WRIST: "3x256x256 -> 3x64x64 (area mean)"}
    backbone = loaded(folders["act64"], resize=64)
    backbone.reset("pick up the black bowl", CONTEXT)
    batch = backbone.batch(real_obs)
    blocks = real_obs.images["agentview"].reshape(64, 4, 64, 4, 3).astype(np.float64).mean(axis=(1, 3))
    expected = torch.from_numpy(np.floor(blocks + 0.5).astype(np.uint8)).permute(2, 0, 1)[None].float() / 255
    assert batch[IMAGE].shape == (1, 3, 64, 64) and torch.equal(batch[IMAGE], expected)  # the mean of 4x4 blocks
    assert backbone.act(real_obs).shape == (20, 7)
    # what it reads, declared before it loads (ACT tokenises no instruction)
    assert LeRobotPolicy.reads(backbone.params) == {"camera:agentview", "camera:robot0_eye_in_hand", "proprio"}


def test_a_policy_that_tokenises_the_task_reads_the_instruction(folders, tmp_path):
    copy = tmp_path / "vla"
    copy.mkdir()
    for f in folders["act"].iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    pre = json.loads((copy / "policy_preprocessor.json").read_text())
    assert not inspect_folder(str(copy), ()).reads_instruction
    pre["steps"].append({"registry_name": "tokenizer_processor", "config": {}})  # as SmolVLA and pi0 save it
    (copy / "policy_preprocessor.json").write_text(json.dumps(pre))
    assert inspect_folder(str(copy), ()).reads_instruction
    assert "instruction" in LeRobotPolicy.reads(LeRobotParams(path=str(copy)))


# -- what the policy is fed, against LeRobot's own LIBERO path -------------------------------------------------------
def lerobot_reference_batch(obs, instruction: str) -> dict:
    """lerobot-eval's observation for LIBERO: raw robosuite frames and robot state through `preprocess_observation`
    and `LiberoProcessorStep` (which rotates the images and builds the 8-D state itself)."""
    from lerobot.envs.utils import preprocess_observation
    from lerobot.processor.env_processor import LiberoProcessorStep

    raw = {"pixels": {"image": obs.images["agentview"][::-1, ::-1][None].copy(),
                      "image2": obs.images["robot0_eye_in_hand"][::-1, ::-1][None].copy()},
           "robot_state": {"eef": {"pos": obs.robot["robot0_eef_pos"][None], "quat": obs.robot["robot0_eef_quat"][None]},
                           "gripper": {"qpos": obs.robot["robot0_gripper_qpos"][None]}}}
    batch = preprocess_observation(raw)
    batch["task"] = [instruction]
    return LiberoProcessorStep().observation(batch)


def test_the_batch_is_lerobot_evals_libero_observation(folders, real_obs):
    backbone = loaded(folders["act"])
    backbone.reset("pick up the black bowl", CONTEXT)
    ours = backbone.batch(real_obs)
    ref = lerobot_reference_batch(real_obs, "pick up the black bowl")
    for key in (IMAGE, WRIST):
        assert ours[key].shape == (1, 3, 256, 256) and ours[key].dtype == torch.float32
        assert torch.equal(ours[key], ref[key])
    assert ours["observation.state"].dtype == torch.float32
    torch.testing.assert_close(ours["observation.state"], ref["observation.state"], atol=1e-6, rtol=0)
    assert ours["task"] == ["pick up the black bowl"]


def test_a_chunk_is_what_select_action_would_execute(folders, real_obs):
    backbone = loaded(folders["act"], chunk_size=10)
    backbone.reset("pick up the black bowl", CONTEXT)
    chunk = backbone.act(real_obs)
    assert backbone.spec().chunk_size == 10 and chunk.shape == (10, 7)
    # LeRobot by hand: its own processors and policy, select_action once per step on the same observation.
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(folders["act"])
    config.device, config.n_action_steps = "cpu", 10
    policy = get_policy_class(config.type).from_pretrained(folders["act"], config=config).eval()
    pre, post = make_pre_post_processors(config, pretrained_path=str(folders["act"]))
    policy.reset()
    batch = pre(backbone.batch(real_obs))
    with torch.inference_mode():
        expected = np.stack([post(policy.select_action(batch)).double().numpy()[0] for _ in range(10)])
    np.testing.assert_allclose(chunk, expected, rtol=1e-6, atol=1e-7)
    # The next query computes a new chunk from the new observation rather than popping stale actions.
    moved = real_obs.replace(proprio=real_obs.proprio + 0.05)
    assert not np.allclose(backbone.act(moved), chunk)


def test_temporal_ensembling_is_lerobots_own_act_ensembler(folders, real_obs):
    """`temporal_ensemble=C` is lerobot-eval's `--policy.temporal_ensemble_coeff=C --policy.n_action_steps=1`: one
    action per query, each the weighted mean of every chunk so far that predicted it."""
    backbone = loaded(folders["act"], temporal_ensemble=0.01)
    assert backbone.describe()["query_mode"] == "step" and backbone.spec().chunk_size == 1
    assert backbone.describe()["temporal_ensemble_coeff"] == 0.01
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(folders["act"])
    config.device, config.n_action_steps, config.temporal_ensemble_coeff = "cpu", 1, 0.01
    policy = get_policy_class(config.type).from_pretrained(folders["act"], config=config).eval()
    pre, post = make_pre_post_processors(config, pretrained_path=str(folders["act"]))
    observations = [real_obs.replace(proprio=real_obs.proprio + 0.05 * k) for k in range(3)]
    backbone.reset("pick up the black bowl", CONTEXT)
    ours = np.concatenate([backbone.act(o) for o in observations])
    policy.reset()
    with torch.inference_mode():
        expected = np.stack([post(policy.select_action(pre(backbone.batch(o)))).double().numpy()[0]
                             for o in observations])
    np.testing.assert_allclose(ours, expected, rtol=1e-6, atol=1e-7)
    # Not the plain step-by-step policy: from the second step on, earlier chunks are averaged in.
    plain = loaded(folders["act"], chunk_size=1)
    plain.reset("pick up the black bowl", CONTEXT)
    unensembled = np.concatenate([plain.act(o) for o in observations])
    np.testing.assert_allclose(ours[0], unensembled[0], rtol=1e-6, atol=1e-7)
    assert not np.allclose(ours[1:], unensembled[1:])
    with pytest.raises(UsageError, match="has no temporal ensembling"):
        inspect_folder(str(folders["diffusion"]), (), temporal_ensemble=0.01)
    with pytest.raises(UsageError, match="drop n_action_steps=10"):
        inspect_folder(str(folders["act"]), (), n_action_steps=10, temporal_ensemble=0.01)


def test_diffusion_with_history_steps_one_action_at_a_time_and_repeats(folders, real_obs):
    backbone = loaded(folders["diffusion"])
    spec = backbone.spec()
    assert backbone.describe()["query_mode"] == "step" and spec.chunk_size == 1  # n_obs_steps = 2
    runs = []
    for _ in range(2):
        backbone.reset("pick up the black bowl", CONTEXT)
        runs.append(np.concatenate([backbone.act(real_obs) for _ in range(3)]))
    assert runs[0].shape == (3, 7) and np.array_equal(runs[0], runs[1])  # seeded per episode: the run repeats
    other = EpisodeContext("libero_spatial", 0, "t0", 1, 0, "unguarded", 220)
    backbone.reset("pick up the black bowl", other)
    assert not np.array_equal(backbone.act(real_obs), runs[0][:1])  # another episode draws other noise


def test_which_policies_resample_on_a_requery(folders, real_obs, tmp_path):
    """Diffusion samples noise (a re-query is a fresh sample), ACT's inference latent is zero (the same chunk);
    in step mode no policy re-samples (a second select_action would pop its queue)."""
    from harness.plugins.lerobot.policy import samples_at_inference

    act = loaded(folders["act"], chunk_size=10)
    act.reset("pick up the black bowl", CONTEXT)
    assert act.stochastic is False and act.describe()["stochastic"] is False
    assert np.array_equal(act.act(real_obs), act.act(real_obs))
    chunked = loaded(save_policy(tmp_path / "diffusion-1", "diffusion", n_obs_steps=1))
    chunked.reset("pick up the black bowl", CONTEXT)
    assert chunked.describe()["query_mode"] == "chunk" and chunked.stochastic is True
    assert not np.allclose(chunked.act(real_obs), chunked.act(real_obs))  # new noise, same observation
    assert loaded(folders["diffusion"]).stochastic is False  # n_obs_steps = 2: step mode
    from types import SimpleNamespace

    assert samples_at_inference(SimpleNamespace(type="pi0_fast", temperature=0.7))
    assert not samples_at_inference(SimpleNamespace(type="pi0_fast", temperature=0.0))
    assert samples_at_inference(SimpleNamespace(type="smolvla")) and not samples_at_inference(SimpleNamespace(type="act"))


# -- real episodes through the CLI ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kind, opts, steps, chunk, workers",
    # ACT in chunks through a worker process; diffusion (2 observations of history) a step at a time, in-process.
    [("act", ["n_action_steps=10"], 20, 10, "1"), ("diffusion", [], 10, 1, "0")],
)
def test_a_policy_runs_a_real_libero_episode(folders, tmp_path, kind, opts, steps, chunk, workers):
    out = tmp_path / "run"
    extra = [a for o in opts for a in ("--backbone-opt", o)]
    result = run_cli("run", "--suite", "spatial", "--tasks", "0", "--episodes", "1", "--backbone", "lerobot",
                     "--backbone-opt", f"path={folders[kind]}", "--backbone-opt", "device=cpu", *extra,
                     "--max-steps", str(steps), "--workers", workers, "--save-trajectories", "--no-progress",
                     "--out", str(out), env={"HF_HUB_OFFLINE": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    record = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert record["error"] is None and record["backbone"] == "lerobot" and record["steps"] == steps
    assert record["policy_queries"] == steps // chunk and record["out_of_bounds_actions"] == 0
    traj = np.load(out / record["trajectory"])
    executed = traj["executed"]
    assert executed.shape == (steps, 7) and np.all(np.abs(executed) <= 1) and np.abs(executed).max() > 0
    assert np.array_equal(executed, traj["proposals"])
    assert set(np.diff(traj["proposal_offsets"]).tolist()) == {chunk}
    loaded_facts = json.loads((out / "manifest.json").read_text())["backbone"]["loaded"]
    facts = loaded_facts["describe"]
    assert facts["policy_type"] == kind and facts["checkpoint"] == str(folders[kind].resolve())
    assert facts["checkpoint_digest"] == folder_digest(folders[kind])
    assert facts["device"] == "cpu" and facts["dtype"] == "float32" and facts["versions"]["lerobot"] == "0.4.4"
    assert loaded_facts["spec"]["chunk_size"] == chunk and loaded_facts["spec"]["cameras"] == list(CAMERAS)
