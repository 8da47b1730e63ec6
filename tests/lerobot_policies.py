"""Small LeRobot policies with random weights, saved as training saves them: for tests and benchmarks alike (a
helper module, not a test module, so that benchmarks need not import a test)."""

from __future__ import annotations

from pathlib import Path

from harness.interfaces.backbone import EpisodeContext

import torch

IMAGE = "observation.images.image"
WRIST = "observation.images.image2"


def save_policy(folder: Path, kind: str, size: int = 256, **overrides) -> Path:
    """A randomly initialised policy with made-up dataset statistics, saved as training would save it (trained on
    frames of `size` x `size`)."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    inputs = {IMAGE: PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)),
              WRIST: PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)),
              "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,))}
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}
    common = dict(input_features=inputs, output_features=outputs, pretrained_backbone_weights=None, device="cpu")
    if kind == "act":
        config = ACTConfig(**{**common, **dict(dim_model=32, n_heads=2, dim_feedforward=64, n_encoder_layers=1,
                                               n_decoder_layers=1, chunk_size=20, n_action_steps=20, use_vae=False),
                              **overrides})
    else:
        config = DiffusionConfig(**common, horizon=16, n_action_steps=8, down_dims=(16, 32), num_inference_steps=4,
                                 crop_shape=(84, 84), spatial_softmax_num_keypoints=8, **overrides)
    stats = {key: {"mean": torch.full((3, 1, 1), 0.45), "std": torch.full((3, 1, 1), 0.25),
                   "min": torch.zeros(3, 1, 1), "max": torch.ones(3, 1, 1)} for key in (IMAGE, WRIST)}
    stats["observation.state"] = {"mean": torch.tensor([-0.1, 0.0, 1.0, 3.0, 0.0, 0.0, 0.02, -0.02]),
                                  "std": torch.full((8,), 0.5), "min": -torch.full((8,), 4.0), "max": torch.full((8,), 4.0)}
    # Small action spread keeps random-weight actions inside [-1, 1] (diffusion clips to [min, max] itself).
    stats["action"] = {"mean": torch.zeros(7), "std": torch.full((7,), 0.05),
                       "min": -torch.full((7,), 0.4), "max": torch.full((7,), 0.4)}
    torch.manual_seed(0)
    policy = get_policy_class(config.type)(config)
    preprocessor, postprocessor = make_pre_post_processors(config, dataset_stats=stats)
    for part in (policy, preprocessor, postprocessor):
        part.save_pretrained(folder)
    return folder


CONTEXT = EpisodeContext("libero_spatial", 0, "t0", 0, 0, "unguarded", 220)


def loaded(folder: Path, **opts):
    """A saved policy folder loaded through `--backbone lerobot`'s own class, on the CPU."""
    from harness.plugins.lerobot import LeRobotParams, LeRobotPolicy

    backbone = LeRobotPolicy(LeRobotParams(path=str(folder), device="cpu", **opts))
    backbone.load()
    return backbone
