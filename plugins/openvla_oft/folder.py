"""An OpenVLA-OFT checkpoint folder, checked without importing torch (the parent process does this before a run).

The official layout (e.g. `moojink/openvla-7b-oft-finetuned-libero-spatial`):
- the HF model: `config.json` whose `auto_map` names the remote classes (`modeling_prismatic.py`, loaded with
  `trust_remote_code`), weights, processor and tokenizer files;
- `dataset_statistics.json`: per dataset key, `action` and `proprio` statistics (q01, q99, mask, ...);
- `action_head--<N>_checkpoint.pt` and `proprio_projector--<N>_checkpoint.pt`, found by pattern as OFT's
  `find_checkpoint_file` does (a name containing the component and "checkpoint"; exactly one of each).
"""

from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.errors import UsageError
from harness.infra.checkpoint import read_json_object

ACTION_DIM = 7
PROPRIO_DIM = 8
# Components of OFT variants this backbone does not run (diffusion head, FiLM): refuse rather than run them wrong.
UNSUPPORTED = {"noisy_action_projector": "diffusion-head", "vision_backbone": "FiLM"}


@dataclass(frozen=True)
class CheckpointLayout:
    folder: Path
    action_head: Path
    proprio_projector: Path
    statistics: dict[str, Any]
    remote_code: tuple[str, ...]


def find_component(folder: Path, pattern: str) -> Path:
    """OFT's `find_checkpoint_file`: exactly one file whose name contains `pattern` and "checkpoint"."""
    hits = sorted(p for p in folder.iterdir() if p.is_file() and pattern in p.name and "checkpoint" in p.name)
    if len(hits) != 1:
        found = ", ".join(p.name for p in hits) or "none"
        raise UsageError(
            f"openvla_oft checkpoint={folder}: expected exactly one {pattern}--<N>_checkpoint.pt, found {found}"
        )
    return hits[0]


def inspect_checkpoint(path: str, trust_remote_code: bool) -> CheckpointLayout:
    if not path:
        raise UsageError("backbone openvla_oft needs --backbone-opt checkpoint=DIR (an OFT checkpoint folder)")
    folder = Path(path).expanduser()
    if not folder.is_dir():
        raise UsageError(f"openvla_oft checkpoint={path}: no such folder")
    for name, variant in UNSUPPORTED.items():
        if any(name in p.name and "checkpoint" in p.name for p in folder.iterdir()):
            raise UsageError(f"openvla_oft checkpoint={path}: {variant} OFT checkpoints are not supported (L1 head only)")
    config = read_json_object(folder / "config.json", f"openvla_oft checkpoint={path}")
    statistics = read_json_object(folder / "dataset_statistics.json", f"openvla_oft checkpoint={path}")
    _check_statistics(statistics, path)
    action_head = find_component(folder, "action_head")
    proprio_projector = find_component(folder, "proprio_projector")
    auto_map = config.get("auto_map") or {}
    model_ref = auto_map.get("AutoModelForVision2Seq")
    if not isinstance(model_ref, str):
        raise UsageError(f"openvla_oft checkpoint={path}: config.json auto_map names no AutoModelForVision2Seq class")
    remote = _remote_code_files(folder, path)
    for file in remote:
        if not (folder / file).is_file():
            raise UsageError(f"openvla_oft checkpoint={path}: config.json refers to {file}, which is not in the folder")
    if not trust_remote_code:
        raise UsageError(
            f"openvla_oft checkpoint={path}: loading it runs the checkpoint's own code ({', '.join(remote)}); "
            "read it, then add --backbone-opt trust_remote_code=true"
        )
    for file in remote:
        _check_remote_imports(folder / file, path)
    return CheckpointLayout(folder, action_head, proprio_projector, statistics, remote)


def unnorm_key(statistics: dict[str, Any], suite: str, requested: str) -> str:
    """`check_unnorm_key` of run_libero_eval.py: the suite's name, else `<suite>_no_noops`; nothing else, ever.

    Un-normalising with another dataset's statistics runs without an error and moves the robot wrongly, so a
    checkpoint without the suite's key is a usage error naming the keys it has, unless `unnorm_key=` names one.
    """
    candidates = [requested] if requested else [suite, f"{suite}_no_noops"]
    for key in candidates:
        if key in statistics:
            return key
    wanted = requested or f"{suite} or {suite}_no_noops"
    raise UsageError(
        f"openvla_oft: dataset_statistics.json has no action statistics for {wanted} (it has: "
        f"{', '.join(statistics)}); name the ones this checkpoint was trained for with --backbone-opt unnorm_key=KEY"
    )


def _remote_code_files(folder: Path, path: str) -> tuple[str, ...]:
    """Every module the folder's `auto_map`s point at (model, config, processor, image processor, tokenizer)."""
    refs: set[str] = set()
    for name in ("config.json", "preprocessor_config.json", "processor_config.json", "tokenizer_config.json"):
        if (folder / name).is_file():
            for ref in (read_json_object(folder / name, f"openvla_oft checkpoint={path}").get("auto_map") or {}).values():
                for item in ref if isinstance(ref, list) else [ref]:
                    if isinstance(item, str) and "." in item and "--" not in item:
                        refs.add(item.rsplit(".", 1)[0] + ".py")
    return tuple(sorted(refs))


def _check_statistics(statistics: dict[str, Any], path: str) -> None:
    if not statistics:
        raise UsageError(f"openvla_oft checkpoint={path}: dataset_statistics.json is empty")
    for key, entry in statistics.items():
        for part, dim in (("action", ACTION_DIM), ("proprio", PROPRIO_DIM)):
            stats = entry.get(part) if isinstance(entry, dict) else None
            ok = isinstance(stats, dict) and all(
                isinstance(stats.get(q), list) and len(stats[q]) == dim for q in ("q01", "q99")
            )
            if not ok:
                raise UsageError(
                    f"openvla_oft checkpoint={path}: dataset_statistics.json {key}.{part} needs q01 and q99 "
                    f"of length {dim}"
                )


def _check_remote_imports(file: Path, path: str) -> None:
    """The official modeling code imports OFT's own `prismatic` package; say so before loading, not after."""
    text = file.read_text(errors="replace")
    packages = set(re.findall(r"^\s*(?:from|import)\s+([A-Za-z_][\w]*)", text, flags=re.MULTILINE))
    if "prismatic" in packages and importlib.util.find_spec("prismatic") is None:
        raise UsageError(
            f"openvla_oft checkpoint={path}: {file.name} imports OFT's `prismatic` package, which is not installed; "
            "install the openvla-oft repository (pip install -e openvla-oft --no-deps)"
        )
