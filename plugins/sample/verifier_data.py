"""The verifier's training data, read from the sample guard's dumps (`harness.plugins.sample.dump`).

A query is kept when the guard had both camera images at it and its label: with `label="expert"` the expert's
(the expert could plan from the state the policy reached), with `label="consequence"` at least one candidate's
simulated outcome (`--guard-opt label=rollout`), which then stands where the expert's distance would: 0 for a
simulated success, 1 for a failure, so the candidates that succeed are preferred to those that fail and two with the
same outcome are a tie. The card counts the rest. Each query's candidates are cut to that query's chunk length
and held at their last action up to the longest chunk (`verifier_model.pad_chunks`, as the selector does at a query).
The outcome of each episode comes from the run's records (a dump never sees it); an episode no record names keeps
its ranking labels and has no outcome for the value head.

Episodes are ordered by their file's sha256, so the same files give the same data (and the same weights) whatever
their paths or the order of `--data`. The data digest is the sha256 of those file digests with their outcomes.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.interfaces.backbone import CAMERAS
from harness.errors import UsageError
from harness.plugins.sample.dump import read_episodes
from harness.plugins.sample.verifier_model import pad_chunks
from harness.plugins.sample.verifier_train import Queries


@dataclass(frozen=True)
class DumpSource:
    """A dump folder and the records.jsonl files that hold its episodes' outcomes."""

    folder: Path
    records: tuple[Path, ...]


def dump_sources(data: list[str], records: list[str] | None = None) -> list[DumpSource]:
    """Dump folders from `--data`; their records are `records` if given, else a records.jsonl in the folder or
    beside it (a dump written inside or next to its run's folder)."""
    out = []
    for item in data:
        folder = Path(item)
        if not folder.is_dir():
            raise UsageError(f"--data {item}: not a folder (give the folder of a run's --guard-opt dump=DIR)")
        if not any(p for p in folder.glob("*.npz") if not p.name.startswith(".")):
            raise UsageError(f"--data {item}: no dumped episodes (*.npz) in it; run the sample guard with "
                             f"--guard-opt dump={item}")
        if records:
            found = tuple(Path(r) for r in records)
        else:
            found = tuple(p for p in (folder / "records.jsonl", folder.parent / "records.jsonl") if p.is_file())
        out.append(DumpSource(folder, found))
    return out


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


LABELS = ("expert", "consequence")


def label_distances(ep: dict[str, Any], label: str) -> np.ndarray:
    """(Q, K) the distance each candidate is ranked by (lower preferred), NaN where the query has no such label."""
    if label == "expert":
        return np.where(ep["expert_ok"][:, None], ep["distance"], np.nan)
    consequence = ep.get("consequence")
    if consequence is None:  # a dump written before the consequence label existed
        return np.full(ep["distance"].shape, np.nan)
    return 1.0 - consequence


def _queries_of(ep: dict[str, Any], episode_id: str, chunk_len: int, label: str) -> Queries | None:
    distances = label_distances(ep, label)
    keep = ep["has_images"] & np.isfinite(distances).any(axis=1)
    rows = np.flatnonzero(keep)
    if not len(rows):
        return None
    cands, dists, valid = [], [], []
    for q in rows:
        t = int(ep["chunk_len"][q])
        c = ep["candidates"][q, :, :t]
        ok = np.isfinite(c).all(axis=(1, 2)) & np.isfinite(distances[q])
        filled = np.where(ok[:, None, None], c, 0.0)
        cands.append(pad_chunks(filled, chunk_len))
        dists.append(np.where(ok, distances[q], np.inf))
        valid.append(ok)
    success = np.nan if ep["success"] is None else float(bool(ep["success"]))
    images = np.stack([ep[cam][rows] for cam in CAMERAS], axis=1)
    return Queries(images, ep["proprio"][rows].astype(np.float32), [ep["instruction"]] * len(rows),
                   np.stack(cands), np.stack(dists), np.stack(valid), np.full(len(rows), success),
                   [episode_id] * len(rows))


def read_queries(sources: list[DumpSource], label: str = "expert") -> tuple[Queries, dict[str, Any], str]:
    """(the kept queries, counts for the card, the data digest); `label` is what ranks the candidates."""
    if label not in LABELS:
        raise UsageError(f"--label {label}: choose one of {', '.join(LABELS)}")
    from harness.plugins.sample.verifier_train import concat

    episodes = []
    for src in sources:
        for ep in read_episodes(src.folder, list(src.records)):
            ep["sha256"] = file_sha256(src.folder / ep["file"])
            episodes.append(ep)
    episodes.sort(key=lambda e: e["sha256"])
    seen = Counter(e["sha256"] for e in episodes)
    if max(seen.values(), default=1) > 1:
        raise UsageError("--data: the same dumped episode is given twice (a folder named twice?)")
    labelled = {e["sha256"]: np.isfinite(label_distances(e, label)).any(axis=1) for e in episodes}
    usable = [e for e in episodes if (e["has_images"] & labelled[e["sha256"]]).any()]
    if not usable:
        guard_label = "expert" if label == "expert" else "rollout"
        raise UsageError(f"--data: no query has both images and the {label} label; run the guard with "
                         f"--guard-opt label={guard_label}")
    chunk_len = max(int(e["chunk_len"][e["has_images"] & labelled[e["sha256"]]].max()) for e in usable)
    parts = [q for e in usable if (q := _queries_of(e, e["sha256"][:16], chunk_len, label)) is not None]
    data = concat(parts)
    total = sum(len(e["step"]) for e in episodes)
    stats = {
        "files": len(episodes),
        "queries": total, "queries_kept": len(data),
        "queries_without_images": int(sum((~e["has_images"]).sum() for e in episodes)),
        "queries_without_label": int(sum((~labelled[e["sha256"]]).sum() for e in episodes)),
        "label": label,
        "episodes_without_outcome": sum(e["success"] is None for e in episodes),
        "successes": sum(bool(e["success"]) for e in episodes),
        "selectors": sorted({str(e["meta"].get("selector")) for e in episodes}),
        "k": sorted({int(e["meta"].get("k", 0)) for e in episodes}),
        "proposals": sorted({str(e["meta"].get("proposal")) for e in episodes}),
        # the stress conditions the episodes ran under ("none": clean), from their records
        "conditions": sorted({str(e["stress"]) for e in episodes if e["stress"] is not None}),
    }
    h = hashlib.sha256()
    for e in episodes:
        h.update(f"{e['sha256']} {e['success']}\n".encode())
    return data, stats, h.hexdigest()
