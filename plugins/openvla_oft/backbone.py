"""`--backbone openvla_oft`: an OpenVLA-OFT checkpoint folder, run as OFT's own LIBERO evaluation runs it.

The official pipeline (moojink/openvla-oft, `run_libero_eval.py` with its LIBERO defaults: L1 regression head,
proprio, two images, center crop, 8 actions open loop), step by step:

1. agentview and wrist frames, rotated 180 degrees (the harness already hands them so);
2. each: JPEG round trip, Lanczos-3 antialiased resize to 224, and (checkpoints trained with image augmentation,
   `center_crop=true`) the 90%-area center crop resized back (`harness.plugins.openvla_oft.preprocess`);
3. the prompt `In: What action should the robot take to {instruction.lower()}?\\nOut:`; the checkpoint's processor
   for each image, pixel values concatenated (agentview first);
4. the 8-D proprio normalised with the checkpoint's q01/q99 to [-1, 1] and clipped;
5. one `predict_action` forward pass of the checkpoint's own model code (it un-normalises dims 0-5 with q01/q99,
   and the backbone checks that it did exactly that) -> an (8, 7) chunk;
6. the gripper: 2x-1, sign, negation (OFT trained with 1 = open).

Loading runs the checkpoint's Python code, so it happens only with an explicit `trust_remote_code=true`, which the
manifest records. Correct numbers also need OFT's transformers fork: `harness.plugins.openvla_oft.env` checks the
environment at load and the backbone warns (screen and manifest) when the check fails.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation
from harness.interfaces.params import param
from harness.interfaces.reach import camera_inputs
from harness.infra.checkpoint import check_device, missing_modules, resolve_device, visible_gpus
from harness.plugins.openvla_oft.folder import CheckpointLayout, inspect_checkpoint, unnorm_key

CHUNK = 8  # NUM_ACTIONS_CHUNK for LIBERO; one forward pass per chunk, executed open loop
PROPRIO_DIM = 8
CAMERAS = ("agentview", "robot0_eye_in_hand")
DTYPES = ("bfloat16", "float32")


@dataclass(frozen=True)
class OFTParams:
    checkpoint: str = param("", help="OFT checkpoint folder (HF model, dataset_statistics.json, action head, projector)")
    trust_remote_code: bool = param(False, help="allow the checkpoint's own Python code to run (required; recorded)")
    device: str = param("auto", choices=("auto", "cpu", "cuda"), help="torch device (auto: cuda when available)")
    center_crop: bool = param(True, help="90%-area center crop, for checkpoints trained with image augmentation")
    dtype: str = param("bfloat16", choices=DTYPES, help="weights and inputs dtype (OFT: bfloat16)")
    num_images: int = param(2, lo=1, hi=2, help="1: agentview only; 2: agentview + wrist (OFT LIBERO)")
    unnorm_key: str = param("", help="dataset_statistics.json key (default: the suite's, e.g. libero_spatial, else "
                            "libero_spatial_no_noops; any other key must be named)")


class OpenVLAOFT(Backbone):
    name = "openvla_oft"
    version = "1.0"
    summary = "OpenVLA-OFT checkpoint (L1 head, proprio, 2 images, 8-action chunks) with its official LIBERO pipeline"
    Params = OFTParams
    extra = "oft"
    # Served, it answers one query at a time: the checkpoint's own `predict_action` takes one prompt ("Only batch size
    # == 1 supported right now", in OFT's `_prepare_input_for_action_prediction`), and batching would mean replacing
    # the checkpoint's forward pass with ours, which OFT's published numbers never ran.
    max_batch = 1

    @classmethod
    def available(cls) -> str | None:
        return missing_modules(("torch", "transformers", "simplejpeg", "PIL"), "oft")

    @classmethod
    def gpu_count(cls, params) -> int:
        return visible_gpus(params.device)

    @classmethod
    def check_params(cls, params: OFTParams) -> None:
        inspect_checkpoint(params.checkpoint, params.trust_remote_code)
        check_device(params.device)

    @classmethod
    def suite_facts(cls, params: OFTParams, suite: str) -> dict[str, Any]:
        layout = inspect_checkpoint(params.checkpoint, params.trust_remote_code)
        return {"unnorm_key": unnorm_key(layout.statistics, suite, params.unnorm_key)}

    def __init__(self, params: OFTParams) -> None:
        super().__init__(params)
        self.layout: CheckpointLayout = inspect_checkpoint(params.checkpoint, params.trust_remote_code)
        self._facts: dict[str, Any] = {}

    def load(self) -> None:
        started = time.perf_counter()
        import torch
        from transformers import AutoModelForVision2Seq, AutoProcessor

        from harness.plugins.openvla_oft import preprocess as pre
        from harness.infra.checkpoint import folder_digest, versions
        from harness.plugins.openvla_oft.env import check_environment
        from harness.plugins.openvla_oft.heads import build_action_head, build_proprio_projector

        folder = str(self.layout.folder.resolve())
        device = resolve_device(torch, self.params.device)
        dtype = getattr(torch, self.params.dtype)
        vla = AutoModelForVision2Seq.from_pretrained(
            folder, torch_dtype=dtype, low_cpu_mem_usage=True, trust_remote_code=True
        )
        vla.vision_backbone.set_num_images_in_input(self.params.num_images)
        vla.eval()
        vla = vla.to(device)
        # _load_dataset_stats: the folder's statistics replace whatever the config carried.
        vla.norm_stats = self.layout.statistics
        processor = AutoProcessor.from_pretrained(folder, trust_remote_code=True)
        llm_dim = int(vla.llm_dim)
        head = build_action_head(self.layout.action_head, llm_dim).to(dtype).to(device).eval()
        projector = build_proprio_projector(self.layout.proprio_projector, llm_dim, PROPRIO_DIM).to(dtype).to(device)
        projector.eval()
        language_model = getattr(vla, "language_model", None)
        attn = getattr(getattr(language_model, "config", None), "_attn_implementation", None) or "sdpa"
        environment = check_environment(attn)
        self.torch, self.pre, self.vla, self.processor = torch, pre, vla, processor
        self.head, self.projector, self.device, self.dtype = head, projector, device, dtype
        self._facts = {
            "checkpoint": folder,
            "checkpoint_digest": folder_digest(folder),
            "trust_remote_code": True,
            "remote_code": list(self.layout.remote_code),
            "model_class": f"{type(vla).__module__.split('.')[-1]}.{type(vla).__name__}",
            "action_head": self.layout.action_head.name,
            "proprio_projector": self.layout.proprio_projector.name,
            "device": device,
            "dtype": self.params.dtype,
            "llm_dim": llm_dim,
            "center_crop": self.params.center_crop,
            "num_images": self.params.num_images,
            "chunk": CHUNK,
            "environment_check": environment,
            "versions": versions("torch", "transformers", "timm", "tokenizers", "pillow", "simplejpeg", "numpy"),
            "load_s": round(time.perf_counter() - started, 2),
        }
        print(f"openvla_oft: loaded {folder} on {device} ({self.params.dtype})", file=sys.stderr)
        for problem in environment["problems"]:
            print(f"openvla_oft: WARNING: {problem}", file=sys.stderr)

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=CHUNK, cameras=CAMERAS[: self.params.num_images], privileged=False, proprio=True)

    @classmethod
    def reads(cls, params: OFTParams) -> frozenset[str]:
        return camera_inputs(CAMERAS[: params.num_images]) | {"proprio", "instruction"}

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.instruction = instruction
        self.key = unnorm_key(self.layout.statistics, context.suite, self.params.unnorm_key)

    def inputs(self, obs: Observation) -> dict[str, Any]:
        """What `get_vla_action` hands `predict_action`: processor outputs (images concatenated) and the proprio."""
        torch, pre = self.torch, self.pre
        prompt = pre.prompt(self.instruction)
        images = [pre.prepare_image(obs.images[c], self.params.center_crop) for c in CAMERAS[: self.params.num_images]]
        batches = [self.processor(prompt, image).to(self.device, dtype=self.dtype) for image in images]
        inputs = batches[0]
        inputs["pixel_values"] = torch.cat([b["pixel_values"] for b in batches], dim=1)
        proprio = pre.normalize_proprio(obs.proprio, self.layout.statistics[self.key]["proprio"])
        return {"inputs": inputs, "proprio": proprio}

    def act(self, obs: Observation) -> np.ndarray:
        self.head.last_output = None
        with self.torch.inference_mode():
            prepared = self.inputs(obs)
            actions, _ = self.vla.predict_action(
                **prepared["inputs"],
                unnorm_key=self.key,
                do_sample=False,
                proprio=prepared["proprio"],
                proprio_projector=self.projector,
                noisy_action_projector=None,
                action_head=self.head,
                use_film=False,
            )
        actions = np.asarray(actions, dtype=np.float64).reshape(CHUNK, -1)
        self._check_unnormalised(actions)
        return self.pre.gripper_to_env(actions)

    def _check_unnormalised(self, actions: np.ndarray) -> None:
        """The checkpoint's code un-normalised the head's output; confirm it used these statistics and Q99 bounds."""
        normalized = self.head.last_output
        if normalized is None:
            raise RuntimeError("the checkpoint's predict_action did not call the action head it was given")
        expected = self.pre.unnormalize_actions(
            normalized.reshape(CHUNK, -1).float().cpu().numpy(), self.layout.statistics[self.key]["action"]
        )
        if expected.shape != actions.shape or not np.allclose(actions, expected, rtol=1e-5, atol=1e-6):
            worst = float(np.max(np.abs(actions - expected))) if expected.shape == actions.shape else float("nan")
            raise RuntimeError(
                f"predict_action returned actions that are not the head's output un-normalised with "
                f"dataset_statistics.json[{self.key!r}] (q01/q99); off by up to {worst:.4g}"
            )

    def describe(self) -> dict[str, Any]:
        return json.loads(json.dumps(self._facts))
