"""A LeRobot policy folder, read without importing torch or lerobot: files, features, and how LIBERO feeds them.

The parent process calls `inspect_folder` before anything is written (so a folder that cannot load is one line and
exit 2); the worker then loads the same folder through LeRobot's own API (`harness.plugins.lerobot.policy`).

LIBERO observations reach a LeRobot policy under the keys of LeRobot's LIBERO datasets and env
(`lerobot/envs/libero.py`, `processor/env_processor.py`): `observation.images.image` (agentview) and
`observation.images.image2` (wrist), both rotated 180 degrees; `observation.state`, the 8-D proprio; `task`, the
instruction. `rename` maps those keys to the ones a checkpoint was trained with, as lerobot-eval's `--rename_map`.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UsageError
from harness.infra.checkpoint import read_json_object

IMAGE_KEYS = {"observation.images.image": "agentview", "observation.images.image2": "robot0_eye_in_hand"}
STATE_KEY = "observation.state"
TASK_KEY = "task"
ACTION_KEY = "action"
PROPRIO_DIM = 8
ACTION_DIM = 7
FRAME_SHAPE = (3, 256, 256)  # what the env renders (channels first, as the policy's features are written)
# A preprocessor step that turns the task text into tokens: the policy reads the instruction.
TOKENIZER_STEPS = ("tokenizer_processor",)
REQUIRED_FILES = ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json")


@dataclass(frozen=True)
class FolderPlan:
    """What the folder's config says, and which LIBERO input feeds each policy input."""

    policy_type: str
    cameras: dict[str, str]  # policy image key -> harness camera
    uses_state: bool
    rename: dict[str, str] = field(default_factory=dict)
    n_obs_steps: int = 1
    n_action_steps: int = 1
    max_action_steps: int | None = None
    temporal_ensemble: bool = False
    image_shapes: dict[str, tuple[int, ...]] = field(default_factory=dict)  # policy image key -> (C, H, W)
    reads_instruction: bool = False
    resize: int = 0  # frames fed at resize x resize (area mean; 0: the native 256x256)


def parse_rename(items: tuple[str, ...]) -> dict[str, str]:
    """`("observation.images.image:observation.images.front", ...)` -> {source: target}."""
    out: dict[str, str] = {}
    for item in items:
        src, sep, dst = item.partition(":")
        if not sep or not src.strip() or not dst.strip():
            raise UsageError(
                f"lerobot rename={item!r}: expected SOURCE:TARGET, e.g. observation.images.image:observation.images.front"
            )
        if src.strip() in out:
            raise UsageError(f"lerobot rename: {src.strip()} is renamed twice")
        out[src.strip()] = dst.strip()
    unknown = [s for s in out if s not in IMAGE_KEYS and s != STATE_KEY]
    if unknown:
        known = ", ".join([*IMAGE_KEYS, STATE_KEY])
        raise UsageError(f"lerobot rename: {unknown[0]} is not a LIBERO input; rename one of {known}")
    return out


def inspect_folder(path: str, rename_items: tuple[str, ...], n_action_steps: int = 0, resize: int = 0,
                   temporal_ensemble: float = 0.0) -> FolderPlan:
    """Check a folder the way loading would fail, without loading it; raise `UsageError` naming the fix."""
    if not path:
        raise UsageError("backbone lerobot needs --backbone-opt path=DIR (a folder written by save_pretrained)")
    folder = Path(path).expanduser()
    if not folder.is_dir():
        raise UsageError(f"lerobot path={path}: no such folder")
    missing = [f for f in REQUIRED_FILES if not (folder / f).is_file()]
    if missing:
        raise UsageError(
            f"lerobot path={path}: not a LeRobot policy folder, missing {', '.join(missing)} "
            "(save the policy and both processors with save_pretrained into one folder)"
        )
    config = read_json_object(folder / "config.json", f"lerobot path={path}")
    preprocessor = read_json_object(folder / "policy_preprocessor.json", f"lerobot path={path}")
    read_json_object(folder / "policy_postprocessor.json", f"lerobot path={path}")
    _check_safetensors(folder / "model.safetensors", path)
    policy_type = config.get("type")
    if not isinstance(policy_type, str) or not policy_type:
        raise UsageError(f"lerobot path={path}: config.json names no policy 'type' (act, diffusion, smolvla, ...)")
    rename = parse_rename(rename_items)
    inputs = _features(config, "input_features", path)
    outputs = _features(config, "output_features", path)
    action = outputs.get(ACTION_KEY)
    if action is None or tuple(action[1]) != (ACTION_DIM,):
        raise UsageError(
            f"lerobot path={path}: the policy outputs {action[1] if action else 'no action'}; LIBERO needs 7-D actions"
        )
    feeds = {rename.get(src, src): cam for src, cam in IMAGE_KEYS.items()}
    state_key = rename.get(STATE_KEY, STATE_KEY)
    cameras: dict[str, str] = {}
    image_shapes: dict[str, tuple[int, ...]] = {}
    uses_state = False
    for key, (ftype, shape) in inputs.items():
        if ftype == "VISUAL":
            if key not in feeds:
                raise UsageError(
                    f"lerobot path={path}: the policy reads image {key}, which LIBERO does not provide; map a "
                    f"camera to it, e.g. rename=observation.images.image:{key} (agentview; image2 is the wrist)"
                )
            _check_image_shape(key, tuple(shape), resize, path)
            cameras[key] = feeds[key]
            image_shapes[key] = tuple(shape)
        elif key == state_key:
            if tuple(shape) != (PROPRIO_DIM,):
                raise UsageError(
                    f"lerobot path={path}: the policy expects {key} of shape {tuple(shape)}; LIBERO's state is 8-D"
                )
            uses_state = True
        elif ftype not in ("LANGUAGE",):
            raise UsageError(f"lerobot path={path}: the policy reads {key} ({ftype}), which LIBERO does not provide")
    n_obs = int(config.get("n_obs_steps", 1) or 1)
    own_steps = int(config.get("n_action_steps", 1) or 1)
    steps = n_action_steps or own_steps
    ensembled = config.get("temporal_ensemble_coeff") is not None
    if temporal_ensemble:
        # ACT's own evaluation mode (lerobot-eval --policy.temporal_ensemble_coeff=C --policy.n_action_steps=1): a
        # chunk every step, each executed action the weighted mean of every chunk that predicted it.
        if "temporal_ensemble_coeff" not in config:
            raise UsageError(f"lerobot temporal_ensemble={temporal_ensemble:g}: a {policy_type} policy has no temporal "
                             "ensembling (ACT's option); leave temporal_ensemble unset")
        if n_action_steps > 1:
            raise UsageError(f"lerobot temporal_ensemble={temporal_ensemble:g} executes one action per query: drop "
                             f"n_action_steps={n_action_steps} (or set it to 1)")
        steps, ensembled = 1, True
    limit = _max_action_steps(config, n_obs)
    if limit is not None and steps > limit:
        raise UsageError(f"lerobot n_action_steps={steps}: this {policy_type} policy predicts at most {limit} actions")
    return FolderPlan(
        policy_type=policy_type,
        cameras=cameras,
        uses_state=uses_state,
        rename=rename,
        n_obs_steps=n_obs,
        n_action_steps=steps,
        max_action_steps=limit,
        temporal_ensemble=ensembled,
        image_shapes=image_shapes,
        reads_instruction=_tokenizes(preprocessor),
        resize=resize,
    )


def _check_image_shape(key: str, shape: tuple[int, ...], resize: int, path: str) -> None:
    """Frames are 3x256x256 (or resize x resize when asked): a policy trained on other frames is refused in one line
    naming the option that feeds it the frames it was trained on, when there is one."""
    fed = FRAME_SHAPE if not resize else (FRAME_SHAPE[0], resize, resize)
    if shape == fed:
        return
    size = "x".join(map(str, shape))
    said = f"lerobot path={path}: the policy was trained on {key} frames of {size}, "
    said += (f"LIBERO renders {'x'.join(map(str, FRAME_SHAPE))}" if not resize
             else f"resize={resize} feeds {'x'.join(map(str, fed))}")
    if len(shape) == 3 and shape[0] == FRAME_SHAPE[0] and shape[1] == shape[2] and FRAME_SHAPE[1] % shape[1] == 0:
        said += (f"; add --backbone-opt resize={shape[1]} to feed {shape[1]}x{shape[1]} area-mean frames (as "
                 f"`rcrm-harness demos --resize {shape[1]}` exports them; recorded in the manifest)")
    else:
        said += "; no resize the harness offers gives those frames (square RGB sizes that divide 256)"
    raise UsageError(said)


def _tokenizes(preprocessor: dict[str, Any]) -> bool:
    steps = preprocessor.get("steps")
    return isinstance(steps, list) and any(isinstance(s, dict) and s.get("registry_name") in TOKENIZER_STEPS
                                           for s in steps)


def _max_action_steps(config: dict[str, Any], n_obs: int) -> int | None:
    # Diffusion-style policies keep actions [n_obs-1, n_obs-1+n_action_steps) of a `horizon`; the others cut their
    # `chunk_size`.
    if isinstance(config.get("horizon"), int):
        return config["horizon"] - n_obs + 1
    if isinstance(config.get("chunk_size"), int):
        return config["chunk_size"]
    return None


def _features(config: dict[str, Any], name: str, path: str) -> dict[str, tuple[str, list[int]]]:
    raw = config.get(name)
    if not isinstance(raw, dict) or not raw:
        raise UsageError(f"lerobot path={path}: config.json has no {name}; was it saved by a trained policy?")
    out = {}
    for key, feat in raw.items():
        if not isinstance(feat, dict) or "type" not in feat or "shape" not in feat:
            raise UsageError(f"lerobot path={path}: config.json {name}.{key} has no type and shape")
        out[key] = (str(feat["type"]), list(feat["shape"]))
    return out


def _check_safetensors(file: Path, path: str) -> None:
    """A safetensors file starts with an 8-byte header length and a JSON header: a truncated or foreign file fails."""
    try:
        with open(file, "rb") as fh:
            head = fh.read(8)
            (length,) = struct.unpack("<Q", head) if len(head) == 8 else (0,)
            header = json.loads(fh.read(length)) if 0 < length < 100_000_000 else None
    except (OSError, ValueError, struct.error):
        header = None
    if not isinstance(header, dict):
        raise UsageError(f"lerobot path={path}: model.safetensors is not a safetensors file")
