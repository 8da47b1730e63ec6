"""The two small torch modules an OFT checkpoint stores beside the VLA, rebuilt so their state dicts load.

OFT keeps them outside the HF model (`prismatic/models/action_heads.py`, `projectors.py`) and passes them into
`predict_action`. The layouts (parameter names and shapes) are what `action_head--<N>_checkpoint.pt` and
`proprio_projector--<N>_checkpoint.pt` contain:

- L1 regression head: `model` = LayerNorm(7*D) -> Linear(7*D, H) -> ReLU -> 2 x [x + ReLU(Linear(LayerNorm(x)))] ->
  LayerNorm(H) -> Linear(H, 7), applied to the action tokens' hidden states regrouped as (batch, 8 actions, 7*D).
- proprio projector: Linear(8, D) -> GELU -> Linear(D, D), one extra token for the 8-D normalised proprio.

Sizes come from the stored tensors, so the same code loads a 7B checkpoint (D = 4096) and the tests' tiny one.
This module imports torch; the backbone imports it only when it loads.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

ACTIONS_PER_CHUNK = 8  # NUM_ACTIONS_CHUNK for LIBERO
ACTION_DIM = 7


class _ResidualBlock(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        # Pre-LayerNorm feed-forward block; the Sequential indices (0 norm, 1 linear) are the stored names.
        self.ffn = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.ffn(x)


class _MLPResNet(nn.Module):
    def __init__(self, blocks: int, input_dim: int, hidden_dim: int, output_dim: int) -> None:
        super().__init__()
        self.layer_norm1 = nn.LayerNorm(input_dim)
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.relu = nn.ReLU()
        self.mlp_resnet_blocks = nn.ModuleList(_ResidualBlock(hidden_dim) for _ in range(blocks))
        self.layer_norm2 = nn.LayerNorm(hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, output_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.fc1(self.layer_norm1(x)))
        for block in self.mlp_resnet_blocks:
            x = block(x)
        return self.fc2(self.layer_norm2(x))


class L1RegressionHead(nn.Module):
    """Maps the 56 action-token hidden states to a normalised (batch, 8, 7) chunk; keeps its last output.

    `last_output` lets the backbone check the un-normalisation the checkpoint's own `predict_action` applied.
    """

    def __init__(self, llm_dim: int, hidden_dim: int, blocks: int = 2) -> None:
        super().__init__()
        self.model = _MLPResNet(blocks, llm_dim * ACTION_DIM, hidden_dim, ACTION_DIM)
        self.last_output: torch.Tensor | None = None

    def predict_action(self, actions_hidden_states: torch.Tensor) -> torch.Tensor:
        batch = actions_hidden_states.shape[0]
        out = self.model(actions_hidden_states.reshape(batch, ACTIONS_PER_CHUNK, -1))
        self.last_output = out.detach()
        return out


class ProprioProjector(nn.Module):
    def __init__(self, llm_dim: int, proprio_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(proprio_dim, llm_dim)
        self.act_fn1 = nn.GELU()
        self.fc2 = nn.Linear(llm_dim, llm_dim)

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act_fn1(self.fc1(proprio)))


def load_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """A component's tensors, without the `module.` prefix DDP training leaves (as OFT's loader strips it)."""
    state = torch.load(str(path), map_location="cpu", weights_only=True)
    return {(k[len("module."):] if k.startswith("module.") else k): v for k, v in state.items()}


def build_action_head(path: str | Path, llm_dim: int) -> L1RegressionHead:
    state = load_state_dict(path)
    try:
        hidden, flat_in = state["model.fc1.weight"].shape
    except KeyError:
        raise ValueError(
            f"{Path(path).name} is not an L1 regression action head (no model.fc1.weight); "
            "diffusion-head OFT checkpoints are not supported"
        ) from None
    if flat_in != llm_dim * ACTION_DIM:
        raise ValueError(f"{Path(path).name} expects hidden size {flat_in // ACTION_DIM}; the VLA's is {llm_dim}")
    blocks = len({k.split(".")[2] for k in state if k.startswith("model.mlp_resnet_blocks.")})
    head = L1RegressionHead(llm_dim, hidden, blocks)
    head.load_state_dict(state, strict=True)
    return head


def build_proprio_projector(path: str | Path, llm_dim: int, proprio_dim: int = 8) -> ProprioProjector:
    state = load_state_dict(path)
    shape = tuple(state["fc1.weight"].shape) if "fc1.weight" in state else None
    if shape != (llm_dim, proprio_dim):
        raise ValueError(f"{Path(path).name} has fc1 of shape {shape}; expected ({llm_dim}, {proprio_dim})")
    projector = ProprioProjector(llm_dim, proprio_dim)
    projector.load_state_dict(state, strict=True)
    return projector
