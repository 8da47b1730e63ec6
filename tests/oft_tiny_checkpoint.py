"""Writes a tiny OpenVLA-OFT checkpoint folder with the official layout, for `tests/test_backbone_oft.py`.

No 7B checkpoint can be downloaded here, so the backbone's real loading code runs on this one: an HF model whose
classes live in the folder's own `configuration_tiny_oft.py` / `modeling_tiny_oft.py` / `processing_tiny_oft.py`
(loaded with `trust_remote_code`, as `modeling_prismatic.py` is), a tokenizer, `dataset_statistics.json`, and
`action_head--<N>_checkpoint.pt` / `proprio_projector--<N>_checkpoint.pt` state dicts in OFT's layout, saved with
DDP's `module.` prefix. The model keeps OFT's `predict_action` contract: it calls the given proprio projector and
action head and un-normalises with `self.norm_stats[unnorm_key]["action"]` (q01/q99, mask), and it remembers its
last inputs so a test can see exactly what the backbone fed it.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

CONFIGURATION = '''
from transformers import PretrainedConfig


class TinyOFTConfig(PretrainedConfig):
    model_type = "tiny_oft"

    def __init__(self, hidden_size=16, vocab_size=64, norm_stats=None, **kwargs):
        self.hidden_size = hidden_size
        self.vocab_size = vocab_size
        self.norm_stats = norm_stats
        super().__init__(**kwargs)
'''

MODELING = '''
import numpy as np
import torch
from torch import nn
from transformers import PreTrainedModel

from .configuration_tiny_oft import TinyOFTConfig

ACTION_DIM = 7
CHUNK = 8


class TinyVision(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.num_images = 1
        self.proj = nn.Linear(3 * 16, dim)

    def set_num_images_in_input(self, n):
        self.num_images = n

    def get_num_images_in_input(self):
        return self.num_images

    def forward(self, pixel_values):
        b = pixel_values.shape[0]
        per_image = pixel_values.reshape(b * self.num_images, 3, 224, 224)
        pooled = nn.functional.adaptive_avg_pool2d(per_image, 4).reshape(b, self.num_images, 48)
        return self.proj(pooled)


class TinyOFTForActionPrediction(PreTrainedModel):
    config_class = TinyOFTConfig

    def __init__(self, config):
        super().__init__(config)
        d = config.hidden_size
        self.llm_dim = d
        self.vision_backbone = TinyVision(d)
        self.embed = nn.Embedding(config.vocab_size, d)
        self.action_queries = nn.Parameter(torch.randn(CHUNK * ACTION_DIM, d))
        self.context = nn.Linear(d, d)
        self.norm_stats = config.norm_stats
        self.last_inputs = None

    def _init_weights(self, module):
        pass

    def predict_action(self, input_ids=None, unnorm_key=None, proprio=None, proprio_projector=None,
                       action_head=None, noisy_action_projector=None, use_film=False, **kwargs):
        pixel_values = kwargs["pixel_values"]
        self.last_inputs = {
            "input_ids": input_ids.detach().cpu().clone(),
            "attention_mask": kwargs["attention_mask"].detach().cpu().clone(),
            "pixel_values": pixel_values.detach().float().cpu().clone(),
            "proprio": np.array(proprio, dtype=np.float64),
            "unnorm_key": unnorm_key,
            "do_sample": kwargs.get("do_sample"),
            "num_images": self.vision_backbone.get_num_images_in_input(),
        }
        dtype = self.embed.weight.dtype
        tokens = [self.vision_backbone(pixel_values.to(dtype)), self.embed(input_ids)]
        if proprio is not None and proprio_projector is not None:
            p = torch.as_tensor(np.asarray(proprio), dtype=dtype, device=pixel_values.device).reshape(1, -1)
            tokens.append(proprio_projector(p).unsqueeze(1))
        context = self.context(torch.cat(tokens, dim=1).mean(dim=1, keepdim=True))
        hidden = torch.tanh(self.action_queries.unsqueeze(0) + context)
        normalized = action_head.predict_action(hidden).reshape(CHUNK, ACTION_DIM).float().cpu().numpy()
        stats = self.norm_stats[unnorm_key]["action"]
        high, low = np.array(stats["q99"]), np.array(stats["q01"])
        mask = np.array(stats.get("mask", np.ones_like(low, dtype=bool)))
        return np.where(mask, 0.5 * (normalized + 1) * (high - low + 1e-8) + low, normalized), hidden
'''

PROCESSING = '''
import numpy as np
import torch
from transformers.image_processing_utils import BatchFeature, ImageProcessingMixin
from transformers.processing_utils import ProcessorMixin


class TinyImageProcessor(ImageProcessingMixin):
    model_input_names = ["pixel_values"]

    def __init__(self, mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25), **kwargs):
        super().__init__(**kwargs)
        self.mean = list(mean)
        self.std = list(std)

    def __call__(self, images, return_tensors="pt", **kwargs):
        images = images if isinstance(images, list) else [images]
        arr = np.stack([np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0 for im in images])
        arr = (arr - np.array(self.mean, dtype=np.float32)) / np.array(self.std, dtype=np.float32)
        return BatchFeature({"pixel_values": torch.from_numpy(arr).permute(0, 3, 1, 2).contiguous()})


class TinyOFTProcessor(ProcessorMixin):
    attributes = ["image_processor", "tokenizer"]
    image_processor_class = "AutoImageProcessor"
    tokenizer_class = "AutoTokenizer"

    def __init__(self, image_processor=None, tokenizer=None, **kwargs):
        super().__init__(image_processor, tokenizer)

    def __call__(self, text, images, return_tensors="pt", **kwargs):
        pixel_values = self.image_processor(images, return_tensors=return_tensors)["pixel_values"]
        text_inputs = self.tokenizer(text, return_tensors=return_tensors)
        return BatchFeature(data={**text_inputs, "pixel_values": pixel_values})
'''

ACTION_Q01 = [-0.6, -0.5, -0.7, -0.05, -0.08, -0.1, 0.0]
ACTION_Q99 = [0.7, 0.6, 0.8, 0.06, 0.1, 0.12, 1.0]
PROPRIO_Q01 = [-0.3, -0.3, 0.85, 2.6, -1.0, -1.0, 0.0, -0.04]
PROPRIO_Q99 = [0.2, 0.35, 1.3, 3.4, 1.0, 1.0, 0.04, 0.0]
STATS_KEY = "libero_spatial_no_noops"  # as OFT's LIBERO checkpoints name it (check_unnorm_key's second choice)
HIDDEN = 16
STEP = 1500  # the <N> in action_head--<N>_checkpoint.pt


def statistics() -> dict:
    return {
        STATS_KEY: {
            "action": {"q01": ACTION_Q01, "q99": ACTION_Q99, "mask": [True] * 6 + [False]},
            "proprio": {"q01": PROPRIO_Q01, "q99": PROPRIO_Q99},
            "num_transitions": 1000,
            "num_trajectories": 10,
        }
    }


def write_checkpoint(folder: Path, words: list[str]) -> Path:
    """Write the folder (model weights drawn from a fixed seed) and return it."""
    import torch
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import AutoConfig, AutoModelForVision2Seq, PreTrainedTokenizerFast

    folder.mkdir(parents=True, exist_ok=True)
    for name, text in (("configuration_tiny_oft.py", CONFIGURATION), ("modeling_tiny_oft.py", MODELING),
                       ("processing_tiny_oft.py", PROCESSING)):
        (folder / name).write_text(textwrap.dedent(text).lstrip())
    vocab = {"[UNK]": 0, "[PAD]": 1}
    for w in words:
        vocab.setdefault(w, len(vocab))
    auto_map = {"AutoConfig": "configuration_tiny_oft.TinyOFTConfig",
                "AutoModelForVision2Seq": "modeling_tiny_oft.TinyOFTForActionPrediction"}
    config = {"model_type": "tiny_oft", "architectures": ["TinyOFTForActionPrediction"], "auto_map": auto_map,
              "hidden_size": HIDDEN, "vocab_size": len(vocab) + 8, "torch_dtype": "bfloat16"}
    (folder / "config.json").write_text(json.dumps(config, indent=2))
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, unk_token="[UNK]", pad_token="[PAD]")
    fast.save_pretrained(folder)
    processor_map = {"AutoProcessor": "processing_tiny_oft.TinyOFTProcessor"}
    tok_config = json.loads((folder / "tokenizer_config.json").read_text())
    tok_config.update(auto_map=processor_map, processor_class="TinyOFTProcessor")
    (folder / "tokenizer_config.json").write_text(json.dumps(tok_config, indent=2))
    (folder / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "TinyImageProcessor", "processor_class": "TinyOFTProcessor",
        "auto_map": {"AutoImageProcessor": "processing_tiny_oft.TinyImageProcessor", **processor_map},
        "mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25]}, indent=2))
    (folder / "dataset_statistics.json").write_text(json.dumps(statistics(), indent=2))

    torch.manual_seed(0)
    cfg = AutoConfig.from_pretrained(folder, trust_remote_code=True)
    model = AutoModelForVision2Seq.from_config(cfg, trust_remote_code=True)
    model.save_pretrained(folder, safe_serialization=True)
    torch.save({f"module.{k}": v for k, v in action_head_state(HIDDEN).items()},
               folder / f"action_head--{STEP}_checkpoint.pt")
    torch.save({f"module.{k}": v for k, v in projector_state(HIDDEN).items()},
               folder / f"proprio_projector--{STEP}_checkpoint.pt")
    return folder


def action_head_state(d: int, hidden: int = 24, blocks: int = 2) -> dict:
    """OFT's L1RegressionActionHead tensors: model.{layer_norm1, fc1, mlp_resnet_blocks.i.ffn.{0,1}, layer_norm2, fc2}."""
    import torch

    g = torch.Generator().manual_seed(1)
    state = {
        "model.layer_norm1.weight": torch.ones(7 * d), "model.layer_norm1.bias": torch.zeros(7 * d),
        "model.fc1.weight": torch.randn(hidden, 7 * d, generator=g) * 0.2, "model.fc1.bias": torch.zeros(hidden),
        "model.layer_norm2.weight": torch.ones(hidden), "model.layer_norm2.bias": torch.zeros(hidden),
        # Small output weights keep the normalised actions well inside [-1, 1].
        "model.fc2.weight": torch.randn(7, hidden, generator=g) * 0.1, "model.fc2.bias": torch.zeros(7),
    }
    for i in range(blocks):
        state[f"model.mlp_resnet_blocks.{i}.ffn.0.weight"] = torch.ones(hidden)
        state[f"model.mlp_resnet_blocks.{i}.ffn.0.bias"] = torch.zeros(hidden)
        state[f"model.mlp_resnet_blocks.{i}.ffn.1.weight"] = torch.randn(hidden, hidden, generator=g) * 0.2
        state[f"model.mlp_resnet_blocks.{i}.ffn.1.bias"] = torch.zeros(hidden)
    return state


def projector_state(d: int, proprio_dim: int = 8) -> dict:
    """OFT's ProprioProjector tensors: fc1 (proprio_dim -> d), fc2 (d -> d)."""
    import torch

    g = torch.Generator().manual_seed(2)
    return {"fc1.weight": torch.randn(d, proprio_dim, generator=g), "fc1.bias": torch.zeros(d),
            "fc2.weight": torch.randn(d, d, generator=g) * 0.3, "fc2.bias": torch.zeros(d)}
