"""What a manifest records about a checkpoint folder: a content digest of its files, and library versions.

Shared by the backbones that load weights from disk (`lerobot`, `openvla_oft`). The digest covers every regular file
under the folder (relative path, size and bytes, in sorted order), so two runs with equal digests used the same
weights, configs and processor files, wherever the folder lived.
"""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import importlib.util
import json
from pathlib import Path
from typing import Any

from harness.errors import UsageError

_CHUNK = 1 << 20
# Caches and editor/VCS leftovers say nothing about the weights.
_SKIP_PARTS = ("__pycache__", ".git", ".cache", ".ipynb_checkpoints")


def folder_files(folder: Path) -> list[Path]:
    """The files a digest covers, sorted by relative path (symlinks, as in a hub snapshot, are followed)."""
    out = []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if any(part in _SKIP_PARTS for part in rel.parts) or not p.is_file():
            continue
        out.append(p)
    return out


def folder_digest(folder: str | Path) -> dict[str, Any]:
    """`{"sha256": ..., "files": n, "bytes": total}` over the folder's files (see the module docstring)."""
    root = Path(folder)
    h = hashlib.sha256()
    total = 0
    files = folder_files(root)
    for p in files:
        size = p.stat().st_size
        total += size
        h.update(f"{p.relative_to(root).as_posix()}\0{size}\0".encode())
        with open(p, "rb") as fh:
            while block := fh.read(_CHUNK):
                h.update(block)
    return {"sha256": h.hexdigest(), "files": len(files), "bytes": total}


def versions(*names: str) -> dict[str, str | None]:
    """Installed versions of the named distributions (None when absent)."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def read_json_object(file: Path, where: str) -> dict[str, Any]:
    """A checkpoint's JSON file as a dict, or a `UsageError` that starts with `where` (e.g. `lerobot path=DIR`)."""
    if not file.is_file():
        raise UsageError(f"{where}: {file.name} is missing")
    try:
        data = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{where}: {file.name} is not readable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{where}: {file.name} is not a JSON object")
    return data


def missing_modules(modules: tuple[str, ...], extra: str) -> str | None:
    """`Backbone.available()` for an extra: None, or which modules are absent and the pip line that brings them."""
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    return f"{', '.join(missing)} missing; pip install 'rcrm-harness[{extra}]'" if missing else None


def resolve_device(torch: Any, requested: str) -> str:
    """`auto` -> cuda when torch sees a GPU, else cpu; `cuda` without a GPU is an error naming the fix."""
    if requested == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if requested == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device=cuda, but torch {torch.__version__} sees no CUDA device here; use device=cpu")
    return requested


def visible_gpus(requested: str) -> int:
    """The GPUs a torch backbone asked to run on `requested` would use here: 0 for the CPU (or no torch)."""
    if requested == "cpu":
        return 0
    try:
        import torch
    except ImportError:
        return 0
    return int(torch.cuda.device_count()) if torch.cuda.is_available() else 0


def check_device(requested: str) -> None:
    """Before anything is written: `device=cuda` on a machine whose torch sees no GPU is a usage error."""
    if requested != "cuda":
        return
    try:
        import torch
    except ImportError:
        return  # `available()` reports the missing extra
    if not torch.cuda.is_available():
        from harness.errors import UsageError

        raise UsageError(f"device=cuda, but torch {torch.__version__} sees no CUDA device here; use device=cpu or auto")
