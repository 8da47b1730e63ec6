"""Plumbing of the built-in sim stressors: MuJoCo names, contact penetration, and what each stressor applied."""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.stressor import SimStressor


def object_id(model: Any, kind: str, name: str) -> int:
    """The id of the MuJoCo object `name` of `kind` ("camera", "joint", "body", ...)."""
    import mujoco  # imported when a sim stressor runs, so `rcrm-harness list` stays fast

    i = mujoco.mj_name2id(model, getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}"), name)
    if i < 0:
        raise ValueError(f"the scene has no {kind} named {name!r}")
    return int(i)


def forward(model: Any, data: Any) -> None:
    import mujoco

    mujoco.mj_forward(model, data)


def contact_depths(model: Any, data: Any) -> dict[tuple[int, int], float]:
    """Deepest penetration (m, >= 0) per pair of root bodies (one root per free object, the robot, the world),
    from the contacts of the last `mj_forward`."""
    out: dict[tuple[int, int], float] = {}
    for i in range(data.ncon):
        c = data.contact[i]
        a = int(model.body_rootid[model.geom_bodyid[c.geom1]])
        b = int(model.body_rootid[model.geom_bodyid[c.geom2]])
        key = (min(a, b), max(a, b))
        out[key] = max(out.get(key, 0.0), max(-float(c.dist), 0.0))
    return out


def new_penetration(
    before: dict[tuple[int, int], float], after: dict[tuple[int, int], float], roots: set[int], tol: float
) -> tuple[tuple[int, int], float] | None:
    """The worst pair involving `roots` that penetrates more than `tol` deeper than before, or None."""
    worst = None
    for pair, depth in after.items():
        if not (pair[0] in roots or pair[1] in roots):
            continue
        extra = depth - before.get(pair, 0.0)
        if extra > tol and (worst is None or extra > worst[1]):
            worst = (pair, extra)
    return worst


def body_name(model: Any, body: int) -> str:
    import mujoco

    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}"


def unit_vector(rng: np.random.Generator, dim: int = 3) -> np.ndarray:
    v = rng.standard_normal(dim)
    return v / np.linalg.norm(v)


def axis_angle_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by `angle` radians about the unit vector `axis`."""
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * np.asarray(axis, dtype=np.float64)])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of two (w, x, y, z) quaternions: the rotation b, then a."""
    aw, av = a[0], np.asarray(a[1:])
    bw, bv = b[0], np.asarray(b[1:])
    return np.concatenate([[aw * bw - av @ bv], aw * bv + bw * av + np.cross(av, bv)])


def rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """`v` rotated by `angle` radians about the unit vector `axis` (Rodrigues)."""
    v, k = np.asarray(v, dtype=np.float64), np.asarray(axis, dtype=np.float64)
    return v * np.cos(angle) + np.cross(k, v) * np.sin(angle) + k * (k @ v) * (1 - np.cos(angle))


class RecordingSimStressor(SimStressor):
    """A sim stressor whose record entry also says what it applied (`applied`: offsets, directions, names)."""

    def reset_state(self) -> None:
        self.applied: dict[str, Any] = {}

    def report(self) -> dict[str, Any]:
        out = super().report()
        out["applied"] = _jsonable(getattr(self, "applied", {}))
        return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [round(float(x), 6) for x in value.ravel()]
    if isinstance(value, (np.floating, float)):
        return round(float(value), 6)
    if isinstance(value, np.integer):
        return int(value)
    return value
