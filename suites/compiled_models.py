"""A disk cache of compiled MuJoCo models: a LIBERO scene's env starts ~2 s sooner from the second run on.

robosuite compiles every scene from XML when an env is built (and at every official hard reset). The first compile
of a scene in a process costs ~2.5 s here, almost all of it decoding the scene's PNG textures and meshes; loading
the same model from MuJoCo's binary format (`mj_saveModel`) costs ~0.3 s and gives the identical model: every
field, small and large, equal (`tests/test_compiled_models.py` compares them with `ModelSnapshot`). So a compiled
model is written once per distinct scene XML and read back by later env constructions, in this or any later run.

The key is the SHA-256 of the XML and the MuJoCo, robosuite and LIBERO versions (the XML names its asset files by
absolute path inside the installed packages, so a package upgrade changes the key). A LIBERO scene's binary is
~280 MB (its textures, decoded), so the folder is bounded: after each write the least recently used files go until
it holds at most `RCRM_HARNESS_MODEL_CACHE_GB` (default 3, one suite's scenes). `RCRM_HARNESS_MODEL_CACHE` names
the folder (default `~/.cache/rcrm-harness/models`) or `off`. A file that cannot be read or written is ignored: the
XML is compiled as without the cache. A partial write left by a writer that was killed (`*.partial`, untouched for
`STALE_PARTIAL_S`) is removed at the next write; a write takes about a second.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from importlib import metadata
from pathlib import Path
from typing import Any

CACHE_ENV = "RCRM_HARNESS_MODEL_CACHE"
LIMIT_ENV = "RCRM_HARNESS_MODEL_CACHE_GB"
DEFAULT_LIMIT_GB = 3.0
# A partial file older than this was left by a writer that died: by age, not by pid, because a shared cache folder
# (an NFS home, containers) sees other machines' writers, whose pids mean nothing here.
STALE_PARTIAL_S = 600.0


def cache_dir() -> Path | None:
    setting = os.environ.get(CACHE_ENV, "")
    if setting.lower() == "off":
        return None
    return Path(setting) if setting else Path.home() / ".cache" / "rcrm-harness" / "models"


def _versions() -> str:
    out = []
    for dist in ("mujoco", "robosuite", "libero"):
        try:
            out.append(f"{dist}={metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            out.append(f"{dist}=?")
    return ";".join(out)


def cache_key(xml: str) -> str:
    return hashlib.sha256(f"{_versions()}\n{xml}".encode()).hexdigest()[:32]


def compile_model(xml: str) -> Any:
    """`mujoco.MjModel.from_xml_string(xml)`, from the cache when this XML was compiled before."""
    import mujoco

    folder = cache_dir()
    if folder is None:
        return mujoco.MjModel.from_xml_string(xml)
    path = folder / f"{cache_key(xml)}.mjb"
    if path.exists():
        try:
            model = mujoco.MjModel.from_binary_path(str(path))
        except (OSError, ValueError):
            model = None  # unreadable (a partial copy, another MuJoCo build): compile and rewrite it
        if model is not None:
            try:
                os.utime(path)  # recently used: the last to be evicted
            except OSError:
                pass  # a read-only cache, or another worker evicted it just now: the model is loaded all the same
            return model
    model = mujoco.MjModel.from_xml_string(xml)
    partial = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=folder, prefix=f"{path.stem}.", suffix=".partial")  # unique per writer
        os.close(fd)
        partial = Path(name)
        mujoco.mj_saveModel(model, str(partial), None)
        os.replace(partial, path)  # atomic: a concurrent reader sees the whole file or none
        partial = None
        _evict(folder, keep=path)
    except (OSError, ValueError):
        pass
    finally:
        if partial is not None:
            partial.unlink(missing_ok=True)
    return model


def _evict(folder: Path, keep: Path) -> None:
    try:
        limit = float(os.environ.get(LIMIT_ENV, DEFAULT_LIMIT_GB)) * 1e9
    except ValueError:
        limit = DEFAULT_LIMIT_GB * 1e9
    files = []
    for path in folder.glob("*.mjb"):
        try:
            files.append((path.stat().st_mtime, path.stat().st_size, path))
        except OSError:
            continue  # removed meanwhile by another worker
    now = time.time()
    for partial in folder.glob("*.partial"):
        try:
            if now - partial.stat().st_mtime > STALE_PARTIAL_S:
                partial.unlink(missing_ok=True)  # a writer killed mid-write: ~280 MB nothing will ever read
        except OSError:
            continue
    total = sum(size for _, size, _ in files)
    for _, size, path in sorted(files):  # oldest use first
        if total <= limit:
            break
        if path != keep:
            path.unlink(missing_ok=True)
            total -= size


def install() -> None:
    """Route robosuite's scene compilation (env construction and the official hard reset) through the cache."""
    from robosuite.utils.binding_utils import MjSim

    if getattr(MjSim.from_xml_string, "_rcrm_cached", False):
        return

    def from_xml_string(cls: type, xml: str) -> Any:
        return cls(compile_model(xml))

    from_xml_string._rcrm_cached = True  # type: ignore[attr-defined]
    MjSim.from_xml_string = classmethod(from_xml_string)
