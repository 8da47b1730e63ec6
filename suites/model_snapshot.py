"""A snapshot of a compiled MuJoCo model, restored at every cheap reset so no edit outlives its episode.

robosuite's official (hard) reset recompiles the model from XML every episode (~2 s here), which also discards
whatever a sim stressor changed in it (camera pose, lights, body positions, friction). The cheap reset keeps the
compiled model, so it must undo those edits itself: it restores every model field from the snapshot taken right after
compilation, before LIBERO's reset writes its per-episode fixture placement.

Two kinds of fields:
- *small* fields (every array under 1 MiB, plus the `opt`, `vis` and `stat` structs: ~0.3 MB for a LIBERO scene)
  are compared and restored at every reset; that costs ~0.3 ms;
- *large* fields (textures, mesh geometry, BVH: ~280 MB) are too big to copy per reset. They are fingerprinted
  (Adler-32, ~0.05-0.1 s) only when a sim stressor was handed the model during the episode, and compared at the next
  reset.

Textures and meshes also live in the GL context (uploaded once, when the context is made), so restoring them in
host memory is not enough: when any GL-resident field changed, the caller must fall back to the official hard
reset, which rebuilds model and context.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

LARGE_BYTES = 1 << 20
# Fields copied into the GL context when it is created (mjr_makeContext): an edit needs a new context.
GL_RESIDENT_PREFIXES = ("tex_", "mesh_", "hfield_", "skin_", "flex_")
STRUCTS = ("opt", "vis", "stat")


def _array_fields(model: Any) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        value = getattr(model, name, None)
        if isinstance(value, np.ndarray):
            out[name] = value
    return out


def _struct_leaves(obj: Any, path: str) -> list[tuple[str, Any, str, Any]]:
    """(dotted path, owner, attribute, value) for every scalar or array inside a mujoco struct."""
    out = []
    for name in dir(obj):
        if name.startswith("_") or name[0].isupper():  # upper case: nested *types*, not values
            continue
        value = getattr(obj, name)
        if callable(value):
            continue
        if isinstance(value, np.ndarray):
            out.append((f"{path}.{name}", obj, name, value.copy()))
        elif isinstance(value, (bool, int, float, np.number)):
            out.append((f"{path}.{name}", obj, name, value))
        elif type(value).__module__.startswith("mujoco"):
            out.extend(_struct_leaves(value, f"{path}.{name}"))
    return out


def _crc(arr: np.ndarray) -> int:
    # Adler-32: a change detector, not a defence against adversaries; ~3x faster than CRC-32 on 280 MB.
    return zlib.adler32(memoryview(np.ascontiguousarray(arr)).cast("B"))


def is_gl_resident(name: str) -> bool:
    return name.startswith(GL_RESIDENT_PREFIXES)


@dataclass
class ModelSnapshot:
    """Small fields by value, large ones by name (fingerprinted on demand)."""

    small: dict[str, np.ndarray]
    struct_values: dict[str, Any]
    large: tuple[str, ...]
    fingerprints: dict[str, int] | None = field(default=None)

    @classmethod
    def take(cls, model: Any) -> "ModelSnapshot":
        arrays = _array_fields(model)
        small = {k: v.copy() for k, v in arrays.items() if v.nbytes < LARGE_BYTES}
        large = tuple(sorted(k for k, v in arrays.items() if v.nbytes >= LARGE_BYTES))
        structs = {}
        for s in STRUCTS:
            for path, _owner, _name, value in _struct_leaves(getattr(model, s), s):
                structs[path] = value
        return cls(small=small, struct_values=structs, large=large)

    # -- large fields ----------------------------------------------------------------------------------------------
    def arm(self, model: Any) -> None:
        """Fingerprint the large fields now (before a sim stressor may edit them); idempotent per episode."""
        if self.fingerprints is None:
            self.fingerprints = {name: _crc(getattr(model, name)) for name in self.large}

    def large_changed(self, model: Any) -> list[str]:
        """Large fields that differ from their fingerprint (none when the snapshot was not armed); disarms."""
        if self.fingerprints is None:
            return []
        changed = [name for name, crc in self.fingerprints.items() if _crc(getattr(model, name)) != crc]
        self.fingerprints = None
        return changed

    # -- small fields ----------------------------------------------------------------------------------------------
    def restore(self, model: Any) -> list[str]:
        """Write every small field and struct value back; return the names of those that had changed."""
        changed = []
        for name, saved in self.small.items():
            current = getattr(model, name)
            if current.shape != saved.shape:
                raise RuntimeError(f"model field {name} changed shape {saved.shape} -> {current.shape}")
            if not np.array_equal(current, saved, equal_nan=True):
                current[...] = saved
                changed.append(name)
        for s in STRUCTS:
            for path, owner, attr, value in _struct_leaves(getattr(model, s), s):
                saved = self.struct_values[path]
                if isinstance(saved, np.ndarray):
                    if not np.array_equal(value, saved, equal_nan=True):
                        getattr(owner, attr)[...] = saved
                        changed.append(path)
                elif value != saved:
                    setattr(owner, attr, saved)
                    changed.append(path)
        return changed

    def differences(self, model: Any) -> list[str]:
        """Small fields and struct values that differ from the snapshot (no restore): for tests and audits."""
        out = [n for n, saved in self.small.items() if not np.array_equal(getattr(model, n), saved, equal_nan=True)]
        for s in STRUCTS:
            for path, _owner, _attr, value in _struct_leaves(getattr(model, s), s):
                saved = self.struct_values[path]
                same = np.array_equal(value, saved, equal_nan=True) if isinstance(saved, np.ndarray) else value == saved
                if not same:
                    out.append(path)
        return out
