"""Does this environment compute OpenVLA-OFT's numbers? What can be checked without the 7B model.

OFT was trained and evaluated with its transformers fork (4.40.1 plus one change: Llama's SDPA attention made fully
bidirectional, `moojink/transformers-openvla-oft`); with stock transformers the same checkpoint runs but attends
causally, and users saw LIBERO-Spatial fall from 98% to 52%. The fork cannot be told from stock 4.40.1 by its version,
so the decisive check is behavioural: a tiny random Llama, built here, is run twice on inputs that differ only in the
last token; with bidirectional attention the first position's output changes, with causal attention it cannot.
The modeling code OFT ships also insists on timm 0.9.x and was written against tokenizers 0.19.1.
"""

from __future__ import annotations

import importlib.metadata as md
from typing import Any

FORK_VERSION = "4.40.1"
TIMM_VERSIONS = ("0.9.10", "0.9.11", "0.9.12", "0.9.16")  # accepted by OFT's modeling_prismatic.py
TOKENIZERS_VERSION = "0.19.1"


def _version(name: str) -> str | None:
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return None


def llama_attends_both_ways(attn_implementation: str = "sdpa") -> bool:
    """Run a 1-layer random Llama on [1,2,3,4] and [1,2,3,5]: does position 0 see the change?"""
    import torch
    from transformers import LlamaConfig, LlamaModel

    config = LlamaConfig(
        vocab_size=8, hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
        num_key_value_heads=2, max_position_embeddings=16, attn_implementation=attn_implementation,
    )
    # Build the probe without touching the global generator a backbone may be seeded from.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = LlamaModel(config).eval()
    ids = torch.tensor([[1, 2, 3, 4], [1, 2, 3, 5]])
    with torch.no_grad():
        out = model(input_ids=ids, attention_mask=torch.ones_like(ids)).last_hidden_state
    return not torch.allclose(out[0, 0], out[1, 0], atol=1e-6)


def check_environment(attn_implementation: str = "sdpa") -> dict[str, Any]:
    """`{"ok", "problems", "transformers", "timm", "tokenizers", "bidirectional_llama", "attn_implementation"}`."""
    versions = {name: _version(name) for name in ("transformers", "timm", "tokenizers")}
    problems = []
    try:
        bidirectional: bool | None = llama_attends_both_ways(attn_implementation)
    except Exception as exc:  # noqa: BLE001 - a probe that cannot run is itself a finding
        bidirectional = None
        problems.append(f"the bidirectional-attention probe failed ({type(exc).__name__}: {exc})")
    if bidirectional is False:
        problems.append(
            f"transformers {versions['transformers']} attends causally ({attn_implementation}): OFT needs its fork "
            "with bidirectional attention (moojink/transformers-openvla-oft); with stock transformers "
            "LIBERO-Spatial fell from 98% to 52%"
        )
    if versions["transformers"] != FORK_VERSION:
        problems.append(f"transformers is {versions['transformers']}, not {FORK_VERSION} (the fork's base)")
    if versions["timm"] not in TIMM_VERSIONS:
        problems.append(f"timm is {versions['timm']}; OFT's modeling code accepts {', '.join(TIMM_VERSIONS)}")
    if versions["tokenizers"] != TOKENIZERS_VERSION:
        problems.append(f"tokenizers is {versions['tokenizers']}, not {TOKENIZERS_VERSION} (OFT's)")
    return {
        "ok": not problems,
        "problems": problems,
        "bidirectional_llama": bidirectional,
        "attn_implementation": attn_implementation,
        **versions,
    }
