"""An exact snapshot of a robosuite/LIBERO environment between two steps, for simulating forward and coming back.

What a step depends on lives in two places:
- MuJoCo's integration state (qpos, qvel, act, controls, applied forces, mocap, the solver's warm start, time),
  taken with `mj_getState(mjSTATE_INTEGRATION | mjSTATE_WARMSTART)`; on restore every derived quantity is recomputed by `mj_forward`
  (robosuite starts each substep with one anyway), and the warm start, which `mj_forward` overwrites, set again;
- Python state in robosuite and LIBERO objects: the env's step counter and `done`, the controllers' goals, the
  robots' force and pose buffers, the observables' sampling clocks and last values, the on-demand cameras' plan, the gripper's
  current command. Every object reachable from the roots whose class comes from robosuite, LIBERO or this package
  is saved attribute by attribute (arrays and containers copied), except the MuJoCo wrappers and the renderers.

NumPy's global generator is saved too (LIBERO's samplers draw from it). Restoring puts every saved attribute back
in place, so one snapshot serves any number of restores. Whether this is exact is tested, not assumed: a path that
went out and came back must continue bit for bit as one that never left (tests/test_sim_snapshot.py).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

STATE_MODULES = ("robosuite.", "libero.", "harness.suites.")
# Wrappers of MuJoCo's structs (restored through mj_setState) and renderers (no state between renders). The models
# are not skipped: most are fixed XML, but a gripper model holds its current command (robosuite's grippers move it
# by a speed per step), and a snapshot that missed it would close the fingers at another rate.
SKIP_MODULES = ("robosuite.utils.binding_utils", "robosuite.renderers")


@dataclass
class Snapshot:
    integration: np.ndarray
    objects: list[tuple[Any, dict[str, Any]]]
    numpy_rng: tuple


def take(model: Any, data: Any, roots: list[Any]) -> Snapshot:
    """The state of the MuJoCo `model`/`data` pair and of every stateful object reachable from `roots`."""
    import mujoco

    spec = _spec(mujoco)
    state = np.empty(mujoco.mj_stateSize(model, spec), dtype=np.float64)
    mujoco.mj_getState(model, data, state, spec)
    saved: list[tuple[Any, dict[str, Any]]] = []
    seen: set[int] = set()
    pending = [r for r in roots if _stateful(r)]
    while pending:
        obj = pending.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        saved.append((obj, {k: _clone(v, pending) for k, v in vars(obj).items()}))
    return Snapshot(integration=state, objects=saved, numpy_rng=np.random.get_state())


def restore(model: Any, data: Any, snapshot: Snapshot) -> None:
    import mujoco

    mujoco.mj_setState(model, data, snapshot.integration, _spec(mujoco))
    mujoco.mj_forward(model, data)
    # mj_forward writes the warm start of the solve it just did: put the saved one back for the next step's.
    mujoco.mj_setState(model, data, snapshot.integration, _spec(mujoco))
    ignored: list[Any] = []
    for obj, attributes in snapshot.objects:
        values = vars(obj)
        values.clear()
        values.update({k: _clone(v, ignored) for k, v in attributes.items()})
    np.random.set_state(snapshot.numpy_rng)


def _spec(mujoco: Any) -> int:
    # The solver's warm start is named on its own: some MuJoCo versions leave it out of mjSTATE_INTEGRATION, and
    # without it the first step after a restore differs (the constraint solver starts elsewhere).
    return int(mujoco.mjtState.mjSTATE_INTEGRATION) | int(mujoco.mjtState.mjSTATE_WARMSTART)


def _stateful(obj: Any) -> bool:
    if not hasattr(obj, "__dict__") or isinstance(obj, type):
        return False
    module = type(obj).__module__ or ""
    return module.startswith(STATE_MODULES) and not module.startswith(SKIP_MODULES)


def _clone(value: Any, pending: list[Any]) -> Any:
    """A copy of `value` that later steps cannot change in place; stateful objects inside are kept by reference
    (queued in `pending`: they are saved on their own)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, (str, bytes, int, float, bool, type(None), np.generic)):
        return value
    if isinstance(value, list):
        return [_clone(v, pending) for v in value]
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return tuple(_clone(v, pending) for v in value)
    if isinstance(value, dict):
        out = copy.copy(value)
        for key in out:
            out[key] = _clone(out[key], pending)
        return out
    if isinstance(value, (set, frozenset)):
        return copy.copy(value)
    if _stateful(value):
        pending.append(value)
    return value
