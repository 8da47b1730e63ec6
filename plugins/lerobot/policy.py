"""`--backbone lerobot`: any LeRobot policy saved with `save_pretrained`, loaded and fed as lerobot-eval does.

Loading goes through LeRobot's own API: `PreTrainedConfig.from_pretrained(dir)` (its `type` picks the class),
`get_policy_class(type).from_pretrained(dir, config=...)`, and `make_pre_post_processors(config, pretrained_path=dir)`
for the saved `policy_preprocessor.json` / `policy_postprocessor.json` pipelines (normalisation, devices, tokenisers).

Each policy step is lerobot-eval's `rollout` step: the observation as `preprocess_observation` + `LiberoProcessorStep`
make it (float32 CHW images in [0, 1], rotated 180 degrees; float32 8-D state; the task text), the preprocessor,
`policy.select_action`, the postprocessor. Two query modes:

- chunk (default when the policy looks at one observation, `n_obs_steps == 1`, and does no temporal ensembling):
  at a query the policy's `select_action` computes its chunk and fills its own action queue; the backbone drains that
  queue at once (`n_action_steps` calls, which only pop) and hands the whole chunk to the harness, so a guard can judge
  it before it runs. The executed actions are exactly lerobot-eval's.
- step (`query=step`, and automatically for `n_obs_steps > 1` or temporal ensembling, whose per-step observations a
  chunk would skip): one `select_action` per environment step, chunk size 1, every frame rendered.
"""

from __future__ import annotations

import copy

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation, chunk_size_param
from harness.errors import UsageError
from harness.infra.frames import check_resize, resize_frame
from harness.interfaces.params import param
from harness.interfaces.reach import camera_inputs
from harness.infra.rng import keyed_generator
from harness.infra.checkpoint import check_device, missing_modules, resolve_device, visible_gpus
from harness.plugins.lerobot.latent import LATENT_CHOICES, PriorLatent
from harness.plugins.lerobot.folder import FRAME_SHAPE, STATE_KEY, TASK_KEY, FolderPlan, inspect_folder

INSTALL_HINT = "pip install 'rcrm-harness[lerobot]'"
# Policy types whose inference draws noise (lerobot 0.4.4): diffusion (DDPM/DDIM from Gaussian noise), the
# flow-matching policies (pi0, pi05, smolvla, groot, xvla, wall_x), VQ-BeT (multinomial over its codes), TD-MPC (MPPI
# noise) and SAC (a sampled Gaussian actor). ACT is not among them: at inference its latent is the prior's zero vector.
# pi0_fast decodes greedily unless its `temperature` is above 0.
SAMPLING_TYPES = frozenset({"diffusion", "pi0", "pi05", "smolvla", "groot", "xvla", "wall_x", "vqbet", "tdmpc", "sac"})


def samples_at_inference(config: Any) -> bool:
    """Whether a policy of this config returns a fresh random sample from each computation of its chunk."""
    if config.type == "pi0_fast":
        return float(getattr(config, "temperature", 0.0) or 0.0) > 0
    return config.type in SAMPLING_TYPES
# Policy types whose chunk is a deterministic function of one observation (no noise drawn, no history): their
# queries can share a forward pass. Diffusion and flow policies draw noise from torch's global generator (seeded per
# episode, see reset), so one batch would mix the clients' draws; they are served one query at a time.
BATCHABLE_TYPES = ("act",)
BATCH_LIMIT = 16


@dataclass(frozen=True)
class LeRobotParams:
    path: str = param("", help="folder written by save_pretrained: config.json, model.safetensors, policy_*processor.json")
    device: str = param("auto", choices=("auto", "cpu", "cuda"), help="torch device (auto: cuda when available)")
    chunk_size: int = chunk_size_param(0, lo=0, hi=10_000, aliases=("n_action_steps",),
                                       help="actions executed per query; 0 = the checkpoint's own "
                                       "(lerobot-eval's --policy.n_action_steps)")
    rename: tuple[str, ...] = param(
        (), help="SOURCE:TARGET key renames, e.g. observation.images.image:observation.images.front (lerobot-eval --rename_map)"
    )
    query: str = param("auto", choices=("auto", "step"), help="auto: whole chunks where that is exact; step: one action per step")
    temporal_ensemble: float = param(0.0, lo=0.0, hi=10.0, help="ACT only: query every step and execute the "
                                     "exponentially weighted mean of the overlapping chunks (lerobot's "
                                     "--policy.temporal_ensemble_coeff; 0.01 in the ACT paper); 0 = the checkpoint's own")
    latent: str = param("zero", choices=LATENT_CHOICES, help="ACT only: zero (lerobot's inference, the default) or "
                        "prior (z ~ N(0, I) from the keyed generator at each computation of a chunk: a stochastic "
                        "backbone, whose re-queries are fresh samples) or requery (the loop's own query keeps the zero "
                        "latent, as lerobot-eval; only a guard's re-queries draw from the prior)")
    resize: int = param(0, lo=0, hi=256, help="feed frames resized to SIZE x SIZE (area mean, exactly as `rcrm-harness "
                        "demos --resize SIZE` exported them); 0 = the native 256x256")


def folder_plan(params: LeRobotParams) -> FolderPlan:
    """The folder checked against every option that changes what it must provide (one call for each place that asks)."""
    return inspect_folder(params.path, params.rename, params.chunk_size, params.resize, params.temporal_ensemble)


class LeRobotPolicy(Backbone):
    name = "lerobot"
    version = "1.0"
    summary = "any LeRobot policy folder (ACT, diffusion, pi0, SmolVLA, ...), fed as lerobot-eval feeds LIBERO"
    Params = LeRobotParams
    extra = "lerobot"

    @classmethod
    def available(cls) -> str | None:
        return missing_modules(("torch", "lerobot"), "lerobot")

    @classmethod
    def gpu_count(cls, params) -> int:
        return visible_gpus(params.device)

    @classmethod
    def check_params(cls, params: LeRobotParams) -> None:
        try:
            check_resize(params.resize)
        except ValueError as exc:
            raise UsageError(f"lerobot {exc}") from None
        plan = folder_plan(params)
        check_device(params.device)
        if params.latent != "zero":
            if plan.policy_type != "act":
                raise UsageError(f"lerobot latent={params.latent}: a {plan.policy_type} policy has no ACT latent; "
                                 "drop the option")
            if params.query == "step" or plan.n_obs_steps > 1 or plan.temporal_ensemble:
                raise UsageError(f"lerobot latent={params.latent}: draws a latent per chunk, so it needs chunk "
                                 "queries; drop query=step / temporal_ensemble")

    @classmethod
    def reads(cls, params: LeRobotParams) -> frozenset[str]:
        plan = folder_plan(params)
        return (camera_inputs(plan.cameras.values()) | ({"proprio"} if plan.uses_state else set())
                | ({"instruction"} if plan.reads_instruction else set()))

    def __init__(self, params: LeRobotParams) -> None:
        super().__init__(params)
        self.plan: FolderPlan = folder_plan(params)
        self.step_mode = params.query == "step" or self.plan.n_obs_steps > 1 or self.plan.temporal_ensemble
        self._facts: dict[str, Any] = {}

    def load(self) -> None:
        started = time.perf_counter()
        try:
            import torch
            from lerobot.configs.policies import PreTrainedConfig
            from lerobot.policies.factory import get_policy_class, make_pre_post_processors
        except ImportError as exc:
            raise RuntimeError(f"lerobot cannot be imported ({exc}): {INSTALL_HINT}") from exc
        from harness.infra.checkpoint import folder_digest, versions

        folder = str(Path(self.params.path).expanduser().resolve())
        device = resolve_device(torch, self.params.device)
        config = PreTrainedConfig.from_pretrained(folder)
        config.device = device
        if self.params.chunk_size:
            config.n_action_steps = self.params.chunk_size
        if self.params.temporal_ensemble:
            config.temporal_ensemble_coeff, config.n_action_steps = self.params.temporal_ensemble, 1
        policy = get_policy_class(config.type).from_pretrained(folder, config=config)
        policy.eval()
        overrides = self._processor_overrides(folder, device)
        self.preprocessor, self.postprocessor = make_pre_post_processors(
            config, pretrained_path=folder, preprocessor_overrides=overrides
        )
        self.torch = torch
        self.policy = policy
        self.n_action_steps = int(config.n_action_steps)
        # A re-query in chunk mode recomputes the chunk (the queue was drained), so a sampling policy gives a fresh
        # sample. In step mode a second select_action at one step would pop the policy's queue or push one
        # observation twice into its history: there a re-query is answered with the loop's action instead.
        self.stochastic = samples_at_inference(config) and not self.step_mode
        self.latent = None
        if self.params.latent != "zero":
            self.latent = PriorLatent(policy.model, config.latent_dim, zero_first=self.params.latent == "requery")
            self.stochastic = True
        self.max_batch = BATCH_LIMIT if self._batchable(config) and self.latent is None else 1
        param0 = next(policy.parameters(), None)
        self._facts = {
            "policy_type": config.type,
            "checkpoint": folder,
            "checkpoint_digest": folder_digest(folder),
            "device": device,
            "dtype": str(param0.dtype).replace("torch.", "") if param0 is not None else None,
            "parameters": int(sum(p.numel() for p in policy.parameters())),
            "query_mode": "step" if self.step_mode else "chunk",
            "resize": self.params.resize or None,
            "stochastic": self.stochastic,
            "latent": self.params.latent,
            "n_action_steps": self.n_action_steps,
            "temporal_ensemble_coeff": getattr(config, "temporal_ensemble_coeff", None),
            "n_obs_steps": self.plan.n_obs_steps,
            "inputs": {key: camera for key, camera in self.plan.cameras.items()}
            | ({self._key(STATE_KEY): "proprio (8-D)"} if self.plan.uses_state else {}),
            "rename": self.plan.rename,
            "image_adaptation": self._adaptation(),
            "processor_overrides": overrides,
            "versions": versions("lerobot", "torch", "torchvision", "transformers", "diffusers", "numpy"),
            "load_s": round(time.perf_counter() - started, 2),
        }
        print(
            f"lerobot: loaded {config.type} from {folder} on {device} ({self._facts['query_mode']} queries, "
            f"{self.n_action_steps} actions each)",
            file=sys.stderr,
        )

    def _processor_overrides(self, folder: str, device: str) -> dict[str, Any]:
        """lerobot-eval's overrides (device; its rename map replaces the saved one), for the steps the folder has."""
        import json

        names = {s.get("registry_name") for s in json.loads(Path(folder, "policy_preprocessor.json").read_text())["steps"]}
        overrides: dict[str, Any] = {}
        if "device_processor" in names:
            overrides["device_processor"] = {"device": device}
        if "rename_observations_processor" in names:
            overrides["rename_observations_processor"] = {"rename_map": {}}
        return overrides

    def _adaptation(self) -> dict[str, str] | None:
        """Which frames are resized to what, and how (None: every frame is fed as rendered)."""
        resized = {key: f"{'x'.join(map(str, FRAME_SHAPE))} -> {'x'.join(map(str, shape))} (area mean)"
                   for key, shape in self.plan.image_shapes.items() if shape != FRAME_SHAPE}
        return resized or None

    def _key(self, key: str) -> str:
        return self.plan.rename.get(key, key)

    def spec(self) -> BackboneSpec:
        cameras = tuple(dict.fromkeys(self.plan.cameras.values()))
        chunk = 1 if self.step_mode else self.plan.n_action_steps
        return BackboneSpec(chunk_size=chunk, cameras=cameras, privileged=False, proprio=self.plan.uses_state)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.instruction = instruction
        self.context = context
        self.policy.reset()
        if self.latent is not None:
            self.latent.reset()
        # Diffusion and flow policies draw noise from torch's global generator: seed it per episode so the same run
        # repeats (the record's determinism), keyed like every other random choice in the harness.
        seed = keyed_generator(context.seed, context.suite, context.task_id, context.scene, "lerobot")
        self.torch.manual_seed(int(seed.integers(0, 2**63 - 1)))

    def batch(self, obs: Observation) -> dict[str, Any]:
        """The observation as lerobot-eval hands it to the preprocessor (batch of one)."""
        torch = self.torch
        out: dict[str, Any] = {}
        for key, camera in self.plan.cameras.items():
            image = torch.from_numpy(np.ascontiguousarray(resize_frame(obs.images[camera], self.params.resize)))
            out[key] = image.permute(2, 0, 1).unsqueeze(0).contiguous().type(torch.float32) / 255
        if self.plan.uses_state:
            out[self._key(STATE_KEY)] = torch.from_numpy(np.asarray(obs.proprio, dtype=np.float32)).unsqueeze(0)
        out[TASK_KEY] = [self.instruction]
        return out

    def act(self, obs: Observation) -> np.ndarray:
        batch = self.preprocessor(self.batch(obs))
        calls = 1 if self.step_mode else self.n_action_steps
        if self.latent is not None:
            self.latent.draw(self.context, obs.step)
        actions = []
        with self.torch.inference_mode():
            for _ in range(calls):
                action = self.postprocessor(self.policy.select_action(batch))
                actions.append(action.detach().to("cpu", self.torch.float64).numpy().reshape(-1))
        return np.stack(actions)

    def describe(self) -> dict[str, Any]:
        return dict(self._facts) | {"max_batch": self.max_batch}

    def snapshot(self) -> Any:
        """The latent's call counter, torch's generator and lerobot's queue of planned actions (not empty between
        calls in step mode): what the next `act` depends on besides its observation."""
        latent = None if self.latent is None else (self.latent._step, self.latent._call, self.latent.next)
        queue = getattr(self.policy, "_action_queue", None)
        return latent, self.torch.get_rng_state(), None if queue is None else copy.copy(queue)

    def restore(self, snapshot: Any) -> None:
        latent, rng, queue = snapshot
        if latent is not None:
            self.latent._step, self.latent._call, self.latent.next = latent
        self.torch.set_rng_state(rng)
        if queue is not None:
            self.policy._action_queue = copy.copy(queue)

    # -- several clients of one loaded policy (rcrm-harness serve) ---------------------------------------------------
    def _batchable(self, config: Any) -> bool:
        return (config.type in BATCHABLE_TYPES and not self.step_mode
                and getattr(config, "temporal_ensemble_coeff", None) is None)

    def session(self) -> "LeRobotPolicy":
        """A client's own policy object over the same modules: `policy.reset()` rebinds its action queues."""
        import copy

        other = copy.copy(self)
        other.policy = copy.copy(self.policy)
        if hasattr(self.policy, "temporal_ensembler"):
            other.policy.temporal_ensembler = copy.deepcopy(self.policy.temporal_ensembler)
        return other

    def act_batch(self, sessions, observations) -> list[np.ndarray]:
        """One `predict_action_chunk` over every client's preprocessed observation: what `select_action` computes
        when its queue is empty, for each row (equal to a lone query up to float32 rounding of the batched kernels)."""
        if self.max_batch == 1 or len(sessions) == 1:
            return super().act_batch(sessions, observations)
        torch = self.torch
        singles = [s.preprocessor(s.batch(o)) for s, o in zip(sessions, observations)]
        batch: dict[str, Any] = {}
        for key, first in singles[0].items():
            values = [b[key] for b in singles]
            if isinstance(first, torch.Tensor):
                batch[key] = torch.cat(values, dim=0)
            elif isinstance(first, list):
                batch[key] = [v for value in values for v in value]
            else:
                batch[key] = first
        with torch.inference_mode():
            chunk = self.policy.predict_action_chunk(batch)[:, : self.n_action_steps]
            steps = [self.postprocessor(chunk[:, t]).detach().to("cpu", torch.float64).numpy()
                     for t in range(chunk.shape[1])]
        return [np.stack([step[i] for step in steps]) for i in range(len(sessions))]
