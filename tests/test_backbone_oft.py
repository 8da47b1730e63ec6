"""`openvla_oft`: each step of OFT's LIBERO pipeline on known inputs, and the real loading code on a tiny checkpoint.

Image steps are compared with TensorFlow's own results (`tests/data/oft_tf_reference.npz`, made by
`tests/data/make_oft_tf_reference.py` with tensorflow-cpu: OFT ran these steps in TensorFlow). No 7B checkpoint can
be downloaded here, so `tests/oft_tiny_checkpoint.py` writes a folder with the official layout whose model code is
loaded through `trust_remote_code`, and it runs through the plugin in a real LIBERO episode.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

# No skip when the oft extra is missing: the README's test command installs every extra, so an ImportError here
# means the environment is incomplete (`./setup.sh --all`).
import simplejpeg  # noqa: E402,F401
import torch  # noqa: E402
import transformers  # noqa: E402,F401

from harness.interfaces.backbone import EpisodeContext  # noqa: E402
from harness.errors import UsageError  # noqa: E402
from harness.plugins.openvla_oft import preprocess as pre  # noqa: E402
from harness.infra.checkpoint import folder_digest  # noqa: E402
from harness.plugins.openvla_oft import OFTParams, OpenVLAOFT  # noqa: E402
from harness.plugins.openvla_oft.folder import inspect_checkpoint, unnorm_key  # noqa: E402
from harness.plugins.openvla_oft.heads import build_action_head, build_proprio_projector  # noqa: E402
from tests import oft_tiny_checkpoint as tiny  # noqa: E402
from tests.backbone_helpers import libero_observation  # noqa: E402
from tests.conftest import run_cli  # noqa: E402

REFERENCE = Path(__file__).parent / "data" / "oft_tf_reference.npz"
CONTEXT = EpisodeContext("libero_spatial", 0, "t0", 0, 0, "unguarded", 220)


@pytest.fixture(scope="module")
def tf_reference():
    ref = np.load(REFERENCE)
    return {k: ref[k] for k in ref.files}


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    assert a.shape == b.shape and a.dtype == np.uint8 == b.dtype
    return np.abs(a.astype(np.int16) - b.astype(np.int16))


# -- images, against TensorFlow -------------------------------------------------------------------------------------
def test_jpeg_round_trip_gives_tensorflows_pixels(tf_reference):
    for frame, expected in zip(tf_reference["frames"], tf_reference["jpeg"]):
        assert _diff(pre.jpeg_round_trip(frame), expected).max() == 0


def test_lanczos_resize_is_within_one_level_of_tensorflow(tf_reference):
    for frame, expected in zip(tf_reference["frames"], tf_reference["lanczos"]):
        d = _diff(pre.lanczos_resize(frame), expected)
        assert d.max() <= 1 and (d > 0).mean() < 0.01


def test_resize_for_policy_is_within_one_level_of_tensorflow(tf_reference):
    for frame, expected in zip(tf_reference["frames"], tf_reference["resized"]):
        d = _diff(pre.resize_for_policy(frame), expected)
        assert d.max() <= 1 and (d > 0).sum() <= 50  # measured: 0 to 18 of 150,528 values


def test_center_crop_gives_tensorflows_pixels(tf_reference):
    for resized, expected in zip(tf_reference["resized"], tf_reference["cropped"]):
        assert _diff(pre.center_crop(resized), expected).max() == 0


def test_center_crop_keeps_the_central_90_percent_of_the_area():
    ramp = np.zeros((224, 224, 3), dtype=np.uint8)
    ramp[:, :, 0] = np.arange(224, dtype=np.uint8)[None, :]
    ramp[:, :, 1] = np.arange(224, dtype=np.uint8)[:, None]
    out = pre.center_crop(ramp)
    # The box spans sqrt(0.9) = 94.87% of each side, from 2.57% in: column 0 samples x = 0.0257 * 223 = 5.72, column
    # 223 samples x = 0.9743 * 223 = 217.28; the uint8 conversion truncates x * 255.5 / 255.
    assert (out[:, 0, 0] == 5).all() and (out[:, -1, 0] == 217).all()
    assert (out[0, :, 1] == 5).all() and (out[-1, :, 1] == 217).all()
    assert (out[:, 112, 0] == 112).all()  # the centre stays put
    assert out.shape == (224, 224, 3)


def test_images_must_be_uint8_rgb():
    with pytest.raises(ValueError, match="uint8 HxWx3"):
        pre.jpeg_round_trip(np.zeros((256, 256, 3), dtype=np.float32))


# -- text, proprio, actions ------------------------------------------------------------------------------------------
def test_prompt_lowercases_the_instruction():
    assert pre.prompt("Put the Bowl on the Plate") == "In: What action should the robot take to put the bowl on the plate?\nOut:"


def test_proprio_maps_q01_q99_to_minus_one_one_and_clips():
    stats = {"q01": [0.0, -1.0, 0.0], "q99": [2.0, 1.0, 4.0], "mask": [True, True, False]}
    out = pre.normalize_proprio(np.array([1.0, 3.0, 0.5]), stats)
    np.testing.assert_allclose(out, [0.0, 1.0, 0.5], atol=1e-7)  # mid -> 0; above q99 -> clipped; unmasked kept
    assert pre.normalize_proprio(np.array([-5.0, -1.0, 9.0]), stats).tolist() == [-1.0, -1.0, 1.0]


def test_unnormalisation_maps_minus_one_one_to_q01_q99_on_masked_dims():
    stats = {"q01": [-0.5] * 6 + [0.0], "q99": [1.5] * 6 + [1.0], "mask": [True] * 6 + [False]}
    a = np.array([[-1.0] * 6 + [0.3], [1.0] * 6 + [0.7], [0.0] * 6 + [0.5]])
    out = pre.unnormalize_actions(a, stats)
    np.testing.assert_allclose(out[0, :6], -0.5)
    np.testing.assert_allclose(out[1, :6], 1.5, atol=1e-7)
    np.testing.assert_allclose(out[2, :6], 0.5, atol=1e-7)
    np.testing.assert_allclose(out[:, 6], [0.3, 0.7, 0.5])  # the gripper stays in [0, 1]


def test_gripper_becomes_libero_convention():
    a = np.zeros((4, 7))
    a[:, 6] = [0.9, 0.1, 0.5, 1.0]  # OFT: 1 = open
    out = pre.gripper_to_env(a)
    assert out[:, 6].tolist() == [-1.0, 1.0, 0.0, -1.0]  # LIBERO: -1 = open; sign(0) stays 0 as in OFT
    assert (out[:, :6] == 0).all() and a[0, 6] == 0.9  # the input is not modified


# -- action head and projector files ---------------------------------------------------------------------------------
def test_heads_load_from_oft_layout_with_ddp_prefix(tmp_path):
    d = 12
    torch.save({f"module.{k}": v for k, v in tiny.action_head_state(d).items()}, tmp_path / "action_head--7_checkpoint.pt")
    torch.save({f"module.{k}": v for k, v in tiny.projector_state(d).items()}, tmp_path / "proprio_projector--7_checkpoint.pt")
    head = build_action_head(tmp_path / "action_head--7_checkpoint.pt", llm_dim=d)
    projector = build_proprio_projector(tmp_path / "proprio_projector--7_checkpoint.pt", llm_dim=d)
    hidden = torch.randn(1, 56, d)
    out = head.predict_action(hidden)
    assert out.shape == (1, 8, 7) and torch.equal(head.last_output, out)
    assert projector(torch.zeros(1, 8)).shape == (1, d)
    with pytest.raises(ValueError, match="hidden size 12"):
        build_action_head(tmp_path / "action_head--7_checkpoint.pt", llm_dim=16)


# -- environment check -----------------------------------------------------------------------------------------------
def test_environment_check_flags_causal_attention(monkeypatch):
    from harness.plugins.openvla_oft.env import check_environment, llama_attends_both_ways

    report = check_environment()
    assert report["bidirectional_llama"] is False and not report["ok"]
    assert any("bidirectional" in p for p in report["problems"])
    # The probe does see bidirectional attention when attention is made non-causal (what OFT's fork does).
    original = torch.nn.functional.scaled_dot_product_attention

    def full_attention(q, k, v, attn_mask=None, dropout_p=0.0, is_causal=False, **kwargs):
        return original(q, k, v, attn_mask=None, dropout_p=dropout_p, is_causal=False, **kwargs)

    monkeypatch.setattr(torch.nn.functional, "scaled_dot_product_attention", full_attention)
    assert llama_attends_both_ways("sdpa") is True


# -- the checkpoint folder -------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, spatial_suite):
    words = pre.prompt(spatial_suite.task(0).instruction).replace("?", " ? ").split()
    return tiny.write_checkpoint(tmp_path_factory.mktemp("oft") / "tiny-oft-libero-spatial", words)


def test_folder_problems_are_one_line_usage_errors(checkpoint, tmp_path):
    with pytest.raises(UsageError, match="trust_remote_code=true"):
        inspect_checkpoint(str(checkpoint), trust_remote_code=False)
    with pytest.raises(UsageError, match="no such folder"):
        inspect_checkpoint(str(tmp_path / "nowhere"), True)
    broken = tmp_path / "two-heads"
    broken.mkdir()
    for f in checkpoint.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    (broken / "action_head--99_checkpoint.pt").write_bytes(b"")
    with pytest.raises(UsageError, match="exactly one action_head"):
        inspect_checkpoint(str(broken), True)
    (broken / "action_head--99_checkpoint.pt").unlink()
    (broken / "dataset_statistics.json").write_text(json.dumps({"x": {"action": {"q01": [0] * 7}}}))
    with pytest.raises(UsageError, match="x.action needs q01 and q99"):
        inspect_checkpoint(str(broken), True)
    stats = tiny.statistics()
    assert unnorm_key(stats, "libero_spatial", "") == tiny.STATS_KEY  # <suite>_no_noops, as check_unnorm_key
    assert unnorm_key({"libero_goal": {}, "libero_goal_no_noops": {}}, "libero_goal", "") == "libero_goal"
    # No silent fallback, not even to a checkpoint's only key: other statistics would move the robot wrongly.
    with pytest.raises(UsageError, match=rf"has: {tiny.STATS_KEY}\); name .* unnorm_key=KEY"):
        unnorm_key(stats, "libero_goal", "")
    with pytest.raises(UsageError, match="has: a, b"):
        unnorm_key({"a": {}, "b": {}}, "libero_goal", "")
    assert unnorm_key(stats, "libero_goal", tiny.STATS_KEY) == tiny.STATS_KEY
    with pytest.raises(UsageError, match="no action statistics for libero_object"):
        unnorm_key(stats, "libero_goal", "libero_object")


def test_remote_code_that_imports_ofts_prismatic_is_refused_naming_the_install(checkpoint, tmp_path):
    """A published OFT checkpoint's modeling_prismatic.py imports OFT's `prismatic` package, which no extra can
    install (it is not on PyPI): such a folder is refused before loading, with the fix, not half-loaded."""
    published = tmp_path / "published-like"
    published.mkdir()
    for f in checkpoint.iterdir():
        (published / f.name).write_bytes(f.read_bytes())
    modeling = published / "modeling_tiny_oft.py"
    # The imports the real modeling_prismatic.py makes from OFT's repository.
    modeling.write_text("from prismatic.training.train_utils import get_current_action_mask\n"
                        "from prismatic.vla.constants import ACTION_DIM, NUM_ACTIONS_CHUNK\n" + modeling.read_text())
    import importlib.util

    assert importlib.util.find_spec("prismatic") is None  # as on any machine with only the `oft` extra
    with pytest.raises(UsageError, match=r"imports OFT's `prismatic` package.*pip install -e openvla-oft"):
        inspect_checkpoint(str(published), True)


def test_a_suite_whose_statistics_the_checkpoint_lacks_is_refused_before_anything_is_written(checkpoint, tmp_path):
    out = tmp_path / "goal"
    args = ["run", "--suite", "goal", "--tasks", "0", "--episodes", "1", "--backbone", "openvla_oft",
            "--backbone-opt", f"checkpoint={checkpoint}", "--backbone-opt", "trust_remote_code=true",
            "--backbone-opt", "device=cpu", "--workers", "0", "--no-progress", "--out", str(out)]
    refused = run_cli(*args, env={"HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf")})
    lines = [line for line in refused.stderr.splitlines() if line.strip()]
    assert refused.returncode == 2 and not out.exists(), refused.stderr
    assert len(lines) == 1 and tiny.STATS_KEY in lines[0] and "unnorm_key=KEY" in lines[0]


def test_backbone_feeds_the_model_as_oft_does(checkpoint, spatial_suite):
    backbone = OpenVLAOFT(OFTParams(checkpoint=str(checkpoint), trust_remote_code=True, device="cpu"))
    backbone.load()
    instruction = spatial_suite.task(0).instruction
    backbone.reset(instruction.upper(), CONTEXT)
    obs = libero_observation(spatial_suite)
    chunk = backbone.act(obs)
    seen = backbone.vla.last_inputs
    assert chunk.shape == (8, 7) and seen["num_images"] == 2 and seen["do_sample"] is False
    assert seen["unnorm_key"] == tiny.STATS_KEY
    # The prompt, lower-cased, tokenised by the checkpoint's own tokenizer.
    expected_ids = backbone.processor.tokenizer(pre.prompt(instruction), return_tensors="pt")["input_ids"]
    assert torch.equal(seen["input_ids"], expected_ids)
    # Agentview first, then wrist, each through the full image chain, concatenated along channels.
    parts = [backbone.processor(pre.prompt(instruction), pre.prepare_image(obs.images[c], True))["pixel_values"]
             for c in ("agentview", "robot0_eye_in_hand")]
    expected_pixels = torch.cat(parts, dim=1).to(torch.bfloat16).float()
    assert seen["pixel_values"].shape == (1, 6, 224, 224) and torch.equal(seen["pixel_values"], expected_pixels)
    np.testing.assert_allclose(seen["proprio"], pre.normalize_proprio(obs.proprio, tiny.statistics()[tiny.STATS_KEY]["proprio"]))
    assert np.all(np.abs(seen["proprio"]) <= 1)
    # The actions: the head's output un-normalised with q01/q99 (dims 0-5), then the gripper conversion.
    normalized = backbone.head.last_output.reshape(8, 7).float().numpy()
    q01, q99 = np.array(tiny.ACTION_Q01), np.array(tiny.ACTION_Q99)
    np.testing.assert_allclose(chunk[:, :6], 0.5 * (normalized[:, :6] + 1) * (q99[:6] - q01[:6] + 1e-8) + q01[:6])
    np.testing.assert_array_equal(chunk[:, 6], -np.sign(2 * normalized[:, 6] - 1))
    # Same inputs, same chunk (one deterministic forward pass).
    assert np.array_equal(backbone.act(obs), chunk)


def test_a_tiny_checkpoint_runs_a_real_libero_episode(checkpoint, tmp_path):
    out = tmp_path / "run"
    env = {"HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf")}
    args = ["run", "--suite", "spatial", "--tasks", "0", "--episodes", "1", "--backbone", "openvla_oft",
            "--backbone-opt", f"checkpoint={checkpoint}", "--backbone-opt", "device=cpu", "--max-steps", "24",
            "--workers", "1", "--save-trajectories", "--no-progress"]
    refused = run_cli(*args, "--out", str(tmp_path / "refused"), env=env)
    assert refused.returncode == 2 and not (tmp_path / "refused").exists()
    error_lines = [line for line in refused.stderr.splitlines() if line.strip()]
    assert len(error_lines) == 1 and "trust_remote_code=true" in error_lines[0]

    result = run_cli(*args, "--backbone-opt", "trust_remote_code=true", "--out", str(out), env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "openvla_oft: WARNING" in result.stderr and "bidirectional" in result.stderr
    record = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert record["error"] is None and record["steps"] == 24 and record["policy_queries"] == 3
    assert record["backbone_facts"] == {"unnorm_key": tiny.STATS_KEY}
    protocol = json.loads((out / "manifest.json").read_text())["protocol"]
    assert protocol["backbone_facts"] == {"unnorm_key": tiny.STATS_KEY}
    traj = np.load(out / record["trajectory"])
    executed = traj["executed"]
    assert executed.shape == (24, 7) and np.all(np.abs(executed) <= 1)
    assert np.array_equal(executed, traj["proposals"]) and np.diff(traj["proposal_offsets"]).tolist() == [8, 8, 8]
    assert set(np.unique(executed[:, 6])) <= {-1.0, 0.0, 1.0}
    q01, q99 = np.array(tiny.ACTION_Q01[:6]), np.array(tiny.ACTION_Q99[:6])
    assert np.all(executed[:, :6] >= 2 * q01 - q99) and np.all(executed[:, :6] <= 2 * q99 - q01)
    loaded = json.loads((out / "manifest.json").read_text())["backbone"]["loaded"]
    facts = loaded["describe"]
    assert facts["checkpoint"] == str(checkpoint.resolve()) and facts["trust_remote_code"] is True
    assert facts["checkpoint_digest"] == folder_digest(checkpoint)
    assert facts["device"] == "cpu" and facts["dtype"] == "bfloat16"
    assert facts["versions"]["torch"] and facts["versions"]["transformers"]
    assert facts["environment_check"]["ok"] is False and facts["environment_check"]["bidirectional_llama"] is False
    assert loaded["spec"]["chunk_size"] == 8 and loaded["spec"]["cameras"] == ["agentview", "robot0_eye_in_hand"]
