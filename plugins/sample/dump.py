"""The sample guard's per-query data for training a verifier (`--guard-opt dump=DIR`): one .npz per episode.

Arrays (Q queries, K candidates, T the episode's longest chunk; shorter chunks NaN-padded):
    agentview, robot0_eye_in_hand   Q x S x S x 3 uint8 (S = `IMAGE_SIZE`, area mean; zeros where not rendered)
    has_images   Q bool             proprio      Q x 8 float64      step     Q int64
    candidates   Q x K x T x 7      chunk_len    Q int64            chosen   Q int64
    expert       Q x T x 7 (NaN where no label)   expert_ok  Q bool  distance  Q x K (NaN where no label)
    consequence  Q x K: each candidate's simulated outcome under `label=rollout`, 1 success, 0 failure (NaN where
                 not simulated)
    instruction  0-d str            meta         0-d str (JSON: suite, task_id, init_index, scene, seed, arm,
                                                  max_steps, and the guard's k, proposal, sigma, selector, label)
The guard never sees the episode's outcome: the record's `guard_report["dump"]` names the file, and
`read_episodes` joins `success` and `steps` from the records.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.interfaces.backbone import CAMERAS
from harness.infra.frames import resize_frame

IMAGE_SIZE = 64
SCHEMA = "rcrm-harness/sample-dump/1"


@dataclass
class EpisodeDump:
    """The queries of one episode, kept until the guard reports."""

    meta: dict[str, Any]
    instruction: str
    rows: list[dict[str, Any]] = field(default_factory=list)
    name: str | None = None

    def add(self, *, images: dict[str, np.ndarray], proprio: np.ndarray, step: int, candidates: np.ndarray,
            chosen: int, expert: np.ndarray | None, distance: np.ndarray | None,
            consequence: np.ndarray | None = None) -> None:
        small = {cam: resize_frame(images[cam], IMAGE_SIZE) if cam in images else None for cam in CAMERAS}
        self.rows.append({"images": small, "proprio": np.asarray(proprio, dtype=np.float64), "step": step,
                          "candidates": np.array(candidates, dtype=np.float64), "chosen": chosen,
                          "expert": expert, "distance": distance, "consequence": consequence})
        if self.name is None:
            # Fixed at the first query, so a report asked for mid-episode (a video overlay) rewrites the same file.
            h = hashlib.blake2b(digest_size=8)
            h.update(json.dumps(self.meta, sort_keys=True).encode())
            h.update(self.rows[0]["candidates"].tobytes() + self.rows[0]["proprio"].tobytes())
            for img in small.values():
                h.update(b"-" if img is None else np.ascontiguousarray(img).tobytes())
            self.name = f"t{self.meta['task_id']}_{self.meta['scene']}_{self.meta['arm']}_{h.hexdigest()}.npz"

    def arrays(self) -> dict[str, np.ndarray]:
        q = len(self.rows)
        k = max((len(r["candidates"]) for r in self.rows), default=0)
        t = max((r["candidates"].shape[1] for r in self.rows), default=0)
        candidates = np.full((q, k, t, 7), np.nan)
        expert = np.full((q, t, 7), np.nan)
        distance = np.full((q, k), np.nan)
        consequence = np.full((q, k), np.nan)
        out: dict[str, np.ndarray] = {}
        for cam in CAMERAS:
            out[cam] = np.zeros((q, IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
        has_images = np.zeros(q, dtype=bool)
        for i, r in enumerate(self.rows):
            c = r["candidates"]
            candidates[i, : len(c), : c.shape[1]] = c
            if r["expert"] is not None:
                expert[i, : len(r["expert"])] = r["expert"]
                distance[i, : len(r["distance"])] = r["distance"]
            if r["consequence"] is not None:
                consequence[i, : len(r["consequence"])] = r["consequence"]
            present = [cam for cam in CAMERAS if r["images"][cam] is not None]
            has_images[i] = len(present) == len(CAMERAS)
            for cam in present:
                out[cam][i] = r["images"][cam]
        out.update(
            has_images=has_images,
            proprio=np.array([r["proprio"] for r in self.rows], dtype=np.float64).reshape(q, -1),
            step=np.array([r["step"] for r in self.rows], dtype=np.int64),
            candidates=candidates,
            chunk_len=np.array([r["candidates"].shape[1] for r in self.rows], dtype=np.int64),
            chosen=np.array([r["chosen"] for r in self.rows], dtype=np.int64),
            expert=expert,
            expert_ok=np.array([r["expert"] is not None for r in self.rows], dtype=bool),
            distance=distance,
            consequence=consequence,
            instruction=np.array(self.instruction),
            meta=np.array(json.dumps({"schema": SCHEMA, **self.meta}, sort_keys=True)),
        )
        return out

    def write(self, folder: str | Path) -> str | None:
        """Write (or rewrite) this episode's file atomically; its name, or None before the first query."""
        if self.name is None:
            return None
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{self.name}.tmp.npz"
        np.savez_compressed(tmp, **self.arrays())
        os.replace(tmp, folder / self.name)
        return self.name


def read_episodes(folder: str | Path, records: list[str | Path] = ()) -> list[dict[str, Any]]:
    """Every dumped episode in `folder` (sorted by name) as a dict of its arrays, `meta` parsed, and `success` and
    `steps` from the first of `records` (records.jsonl files) whose guard report names the file (None if none), and
    `stress`, that record's stress condition (None without a record): the guard that dumps does not know it."""
    from harness.results.records import read_records

    outcomes: dict[str, tuple[bool, int, str]] = {}
    for path in records:
        for rec in read_records(Path(path)):
            name = (rec.guard_report or {}).get("dump")
            if name and name not in outcomes:
                outcomes[name] = (rec.success, rec.steps, rec.stress_id)
    out = []
    for path in sorted(Path(folder).glob("*.npz")):
        if path.name.startswith("."):
            continue
        with np.load(path, allow_pickle=False) as data:
            episode: dict[str, Any] = {key: data[key] for key in data.files}
        episode["instruction"] = str(episode["instruction"])
        episode["meta"] = json.loads(str(episode["meta"]))
        episode["file"] = path.name
        success, steps, stress = outcomes.get(path.name, (None, None, None))
        episode["success"], episode["steps"], episode["stress"] = success, steps, stress
        out.append(episode)
    return out
