"""Demonstrations of a finished run -> a LeRobot dataset (LeRobot's own writer, its current format).

The keys are those of LeRobot's LIBERO datasets, so `lerobot-train` and `--backbone lerobot` need no rename:
`observation.images.image` (agentview), `observation.images.image2` (wrist), `observation.state` (8-D: eef position,
axis-angle, gripper qpos), `action` (7-D: executed, or the demonstrator's intended action, `LABELS`), `task` (the
instruction), at LIBERO's 20 fps. Images are stored as images
(not video), so training reads them without a video decoder. What the export did (resize, source run, which
episodes were kept and why) is written to `meta/rcrm_harness.json` inside the dataset.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.demos.recorder import DEMO_CAMERAS, demo_path, load_demo
from harness.results.records import EpisodeRecord

FPS = 20  # LIBERO's control frequency, and the fps of LeRobot's LIBERO datasets
IMAGE_KEYS = {"agentview": "observation.images.image", "robot0_eye_in_hand": "observation.images.image2"}
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
               "gripper_qpos_left", "gripper_qpos_right"]
ACTION_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]
METADATA_FILE = "meta/rcrm_harness.json"
EXECUTED, INTENDED = "executed", "intended"
LABELS = {
    EXECUTED: "the action the simulator received (after any action stressor)",
    INTENDED: "the demonstrator's own action for the step, before any action stressor or guard (DART-style labels)",
}


@dataclass
class ExportSummary:
    kept: list[dict[str, Any]] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    errors: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0

    def line(self) -> str:
        return (f"{len(self.kept)} episodes ({self.frames} frames) kept, {len(self.failed)} failed and "
                f"{len(self.errors)} with errors left out")


def features(size: int) -> dict[str, Any]:
    side = size or 256
    image = {"dtype": "image", "shape": (side, side, 3), "names": ["height", "width", "channels"]}
    return {
        IMAGE_KEYS["agentview"]: dict(image),
        IMAGE_KEYS["robot0_eye_in_hand"]: dict(image),
        "observation.state": {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": (7,), "names": ACTION_NAMES},
    }


def export(records: list[EpisodeRecord], run_dir: Path, out: Path, *, size: int, repo_id: str,
           keep_failed: bool = False, meta: dict[str, Any] | None = None, label: str = EXECUTED) -> ExportSummary:
    """Write the dataset at `out` (rebuilt from the run's saved episodes, so a resumed run exports the same).

    `label` is what a frame's `action` is: `executed` (what the simulator received) or `intended` (the demonstrator's
    own action for that step, before any action stressor: DART-style data, where the stressor moves the states and
    the labels stay what the expert planned from them). Raises ValueError before anything is written when an episode to keep
    has no intended action for some step."""
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if label not in LABELS:
        raise ValueError(f"label {label!r}: one of {', '.join(LABELS)}")
    labels = {}  # checked for every episode before the old dataset is removed: a refusal loses nothing
    for r in records:
        if r.error is None and (r.success or keep_failed):
            labels[r.pair_key] = action_labels(demo_path(run_dir, r.stress_id, r.task_id, r.init_index, r.arm), label)
    datasets.disable_progress_bars()  # one progress bar (the run's) is enough; "Map" bars per episode are noise

    if out.exists():
        shutil.rmtree(out)
    summary = ExportSummary()
    dataset = LeRobotDataset.create(repo_id=repo_id, fps=FPS, features=features(size), root=out, robot_type="panda",
                                    use_videos=False)
    try:
        for r in sorted(records, key=lambda r: (r.task_id, r.init_index, r.stress_id, r.arm)):
            info = {"task": r.task_id, "init": r.init_index, "stress": r.stress_id, "steps": r.steps}
            if r.error is not None:
                summary.errors.append({**info, "error": r.error.get("type")})
                continue
            if not r.success and not keep_failed:
                summary.failed.append(info)
                continue
            demo = load_demo(demo_path(run_dir, r.stress_id, r.task_id, r.init_index, r.arm))
            if demo["size"] != size:
                raise ValueError(f"episode t{r.task_id} i{r.init_index} was recorded at size {demo['size']}, not {size}")
            for t in range(len(demo["action"])):
                frame = {IMAGE_KEYS[c]: demo["frames"][c][t] for c in DEMO_CAMERAS}
                frame["observation.state"] = demo["state"][t]
                frame["action"] = labels[r.pair_key][t]
                frame["task"] = demo["instruction"]
                dataset.add_frame(frame)
            dataset.save_episode()
            summary.kept.append({**info, "success": bool(r.success), "episode_index": len(summary.kept)})
            summary.frames += len(demo["action"])
    finally:
        dataset.finalize()
    # LeRobot's image writer leaves its (now empty) staging folders behind: they are not part of the dataset
    staging = out / "images"
    if staging.is_dir() and not any(p.is_file() for p in staging.rglob("*")):
        shutil.rmtree(staging)
    doc = {
        "format": "LeRobotDataset written by rcrm-harness demos",
        "resize": size or None,
        "resize_method": "area mean over whole pixel blocks (harness.infra.frames.resize_frame)" if size else None,
        "image_rotation": "180 degrees, as every LIBERO backbone sees its frames",
        "fps": FPS,
        "action_label": label,
        "action_label_means": LABELS[label],
        "kept": summary.kept,
        "failed_left_out": [] if keep_failed else summary.failed,
        "errors_left_out": summary.errors,
        **(meta or {}),
    }
    (out / METADATA_FILE).write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
    return summary


def action_labels(path: Path, label: str) -> np.ndarray:
    """The (steps, 7) actions one saved episode is labelled with; ValueError naming the episode when it has none."""
    with np.load(path, allow_pickle=False) as z:
        if label == EXECUTED:
            return z["action"]
        if "intended" not in z.files:
            raise ValueError(f"{path.name} was recorded before intended actions were kept: record it again, or "
                             f"export with --label {EXECUTED}")
        actions = z["intended"]
    missing = int(np.isnan(actions).any(axis=1).sum())
    if missing:
        raise ValueError(f"{path.name}: {missing} step(s) have no intended action (a layer changed the chunk's length, "
                         f"so no action of the demonstrator's is the one for that step); export with --label {EXECUTED}")
    return actions


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
