"""Dumps in, a verifier model file and its card out: the API behind `rcrm-harness verifier train`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from harness.interfaces.backbone import CAMERAS
from harness.plugins.sample.verifier_card import write_card
from harness.plugins.sample.verifier_data import DumpSource, read_queries
from harness.plugins.sample.verifier_model import InputSpec, save_verifier
from harness.plugins.sample.verifier_train import TrainConfig, train_verifier


def fit_from_dumps(sources: list[DumpSource], out: Path, cfg: TrainConfig = TrainConfig(), *, rounds: int = 1,
                   vocab_size: int = 512, label: str = "expert") -> dict[str, Any]:
    """Train on every kept query of `sources`, write `out` and its card beside it; returns the declaration."""
    data, stats, digest = read_queries(sources, label)
    spec = InputSpec(image_size=int(data.images.shape[2]), cameras=CAMERAS, proprio_dim=int(data.proprio.shape[1]),
                     chunk_len=int(data.candidates.shape[2]), action_dim=int(data.candidates.shape[3]),
                     vocab_size=vocab_size)
    try:
        trained = train_verifier(data, spec, cfg)
    except ValueError as exc:
        from harness.errors import UsageError

        raise UsageError(f"verifier train: {exc}; collect more episodes") from None
    card = {"data": stats, **trained.card}
    meta = save_verifier(out, trained.net, spec, width=cfg.width, data_digest=digest, rounds=rounds, card=card)
    write_card(out, meta)
    return meta
