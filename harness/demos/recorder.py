"""Captures one episode's demonstration in the worker: both cameras, the 8-D state, the executed action and the
backbone's own (intended) action, at every policy step, written as one compressed .npz beside the run's records.
The two actions differ only under an action stressor (or a guard): the export labels frames with either
(`demos --label`). An intended action that does not exist for a step (a layer changed the chunk's length) is NaN.

Frames are the clean observation (before any observation stressor), rotated 180 degrees as every backbone sees them,
and resized by `harness.infra.frames.resize_frame` when a size is given, the same function a backbone's `resize` option
uses at evaluation. Sim stressors act on the world, so their effect is in the frames (augmented data).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from harness.interfaces.backbone import Observation
from harness.infra.frames import resize_frame

# The two LIBERO cameras every published LIBERO dataset carries (agentview, then the wrist camera).
DEMO_CAMERAS = ("agentview", "robot0_eye_in_hand")


def demo_path(run_dir: Path, stress_id: str, task_id: int, init_index: int, arm: str) -> Path:
    safe = "".join(ch if ch.isalnum() or ch in "-_@" else "_" for ch in stress_id)
    return Path(run_dir) / "demos" / f"{safe}_t{task_id}_i{init_index}_{arm}.npz"


class DemoRecorder:
    """`on_step` callback of `run_episode` that keeps every step in memory and writes them once, atomically."""

    def __init__(self, path: Path, size: int = 0, cameras: tuple[str, ...] = DEMO_CAMERAS) -> None:
        self.path = Path(path)
        self.size = size
        self.cameras = cameras
        self.frames: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.intended: list[np.ndarray] = []

    def __call__(self, obs: Observation, action: np.ndarray, intended: np.ndarray | None = None) -> None:
        for cam in self.cameras:
            # a copy: the frame must not change if anyone edits the observation's arrays later
            self.frames[cam].append(np.array(resize_frame(obs.images[cam], self.size), dtype=np.uint8, copy=True))
        self.states.append(np.asarray(obs.proprio, dtype=np.float32).copy())
        self.actions.append(np.asarray(action, dtype=np.float32).copy())
        self.intended.append(np.full(7, np.nan, np.float32) if intended is None
                             else np.asarray(intended, dtype=np.float32).copy())

    @property
    def steps(self) -> int:
        return len(self.actions)

    def save(self, *, success: bool, instruction: str, meta: dict[str, Any]) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + f".tmp{os.getpid()}")
        arrays = {f"frames_{i}": np.stack(self.frames[c]) if self.steps else np.zeros((0, 1, 1, 3), np.uint8)
                  for i, c in enumerate(self.cameras)}
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                cameras=np.array(self.cameras),
                state=np.stack(self.states) if self.steps else np.zeros((0, 8), np.float32),
                action=np.stack(self.actions) if self.steps else np.zeros((0, 7), np.float32),
                intended=np.stack(self.intended) if self.steps else np.zeros((0, 7), np.float32),
                success=np.array(bool(success)),
                instruction=np.array(instruction),
                size=np.array(self.size),
                meta=np.array(repr(sorted(meta.items()))),
                **arrays,
            )
        os.replace(tmp, self.path)
        return self.path


def load_demo(path: Path) -> dict[str, Any]:
    with np.load(path, allow_pickle=False) as z:
        cameras = [str(c) for c in z["cameras"]]
        return {
            "cameras": cameras,
            "frames": {c: z[f"frames_{i}"] for i, c in enumerate(cameras)},
            "state": z["state"],
            "action": z["action"],
            "intended": z["intended"] if "intended" in z.files else None,  # None: recorded before it was kept
            "success": bool(z["success"]),
            "instruction": str(z["instruction"]),
            "size": int(z["size"]),
        }
