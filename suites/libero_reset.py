"""The cheap reset that is bit-identical to robosuite's official hard reset, and the official reset order's RNG.

robosuite's hard reset (what LIBERO and OpenVLA-OFT use) costs ~3 s per episode here: it rebuilds the Python scene
objects (~15 ms), recompiles the MuJoCo model from XML (~2 s), allocates fresh `MjData`, and makes a new GL context
that re-uploads every texture and mesh. Only the first part carries state that matters: the scene objects hold
per-episode state (the Panda gripper's `current_action`, object-state trackers), so a plain soft reset
(`hard_reset=False`) drifts from the official one. `fast_reset` keeps that first part and replaces the rest:

1. rebuild the scene objects exactly as the hard reset does (`_load_model`), and check that the XML they produce
   is the very XML compiled at construction (else: fall back to the hard reset);
2. restore the compiled model's fields from the snapshot taken at construction (undoing sim stressors and
   LIBERO's previous fixture placement); if a GL-resident field (texture, mesh) was edited, fall back;
3. `mj_resetData` + two `mj_forward`: what a freshly allocated `MjData` is after `_initialize_sim` and the GL
   context's creation (each forward warm-starts the next one's constraint solver, so their number matters);
4. the rest of robosuite's reset, unchanged (`_reset_internal`, observables, forced observation).

The official order's RNG: LIBERO's reset draws fixture placements (e.g. the cabinet and stove of LIBERO-Spatial)
from NumPy's *global* generator and writes them into the model; `set_init_state` does not override them. In the
official loop (one env per task, `env.seed(0)`, then episodes 0..49 in order) episode i therefore starts from the
generator state left by i resets. `OfficialRngCursor` gives every episode that state whatever ran on the env
before (another init state, the other arm, nothing at all in a fresh worker), so both arms of a pair see the same
scene and records do not depend on how episodes were spread over workers. (A LIBERO quirk makes this subtler: every
`_load_model` appends the scene's drawer/stove samplers to a list it never clears, so the official reset i draws
i + 2 values per sampler before placing fixtures; `LiberoTaskEnv` gives the list its official length.)
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

import numpy as np

from harness.suites.model_snapshot import ModelSnapshot, is_gl_resident

RESET_MODES = ("fast", "hard")


def construct(bddl_file: str, camera_size: int) -> tuple[Any, ModelSnapshot, str]:
    """Build LIBERO's `OffScreenRenderEnv` as OFT does, capturing the model as compiled (before any reset)."""
    from libero.libero.envs import OffScreenRenderEnv
    from robosuite.environments.base import MujocoEnv

    from harness.suites.compiled_models import install

    install()  # the scene's compiled model from the disk cache when this XML was compiled before (~2 s less)

    captured: list[ModelSnapshot] = []
    original = MujocoEnv.initialize_renderer

    # robosuite's constructor compiles the model, then calls initialize_renderer, then _reset_internal (which
    # writes fixture placements into the model). Between the first two the model is exactly as compiled.
    def capture_then_initialize(self: Any) -> None:
        if not captured:
            captured.append(ModelSnapshot.take(self.sim.model._model))
        original(self)

    MujocoEnv.initialize_renderer = capture_then_initialize
    try:
        env = OffScreenRenderEnv(bddl_file_name=bddl_file, camera_heights=camera_size, camera_widths=camera_size)
    finally:
        MujocoEnv.initialize_renderer = original
    if not captured:  # a subclass overrode initialize_renderer: compile the XML ourselves (slower, same result)
        import mujoco

        captured.append(ModelSnapshot.take(mujoco.MjModel.from_xml_string(env.env.model.get_xml())))
    return env, captured[0], env.env.model.get_xml()


def official_reset(env: Any) -> dict[str, Any]:
    """robosuite's hard reset, through LIBERO's wrapper (which retries when object placement fails)."""
    return env.reset()


def fast_reset(
    env: Any, pristine: ModelSnapshot, xml: str, on_sensors: Callable[[], None]
) -> tuple[dict[str, Any] | None, str]:
    """The hard reset without recompiling; returns (observations, "") or (None, why) when it cannot be exact.

    `on_sensors` runs once the observables have their new sensors and before the forced observation, so camera
    stand-ins can be installed without a render.
    """
    import mujoco
    from robosuite.utils.errors import RandomizationError

    raw = env.env
    changed_large = pristine.large_changed(raw.sim.model._model)
    if changed_large:
        return None, f"large model fields were edited: {changed_large}"
    while True:  # LIBERO's ControlEnv.reset retries a failed placement the same way
        raw._load_model()
        if raw.model.get_xml() != xml:
            return None, "the scene's XML changed"
        model, data = raw.sim.model._model, raw.sim.data._data
        changed = pristine.restore(model)
        gl = [name for name in changed if is_gl_resident(name)]
        if gl:
            return None, f"GL-resident model fields were edited: {gl}"
        mujoco.mj_resetData(model, data)
        # Two forwards, as in the hard reset: `_initialize_sim` runs one, and the new render context that
        # `_reset_internal` then makes runs another. Each feeds its solution to the next one's constraint solver
        # (qacc_warmstart), so with objects in contact one forward fewer changes the trajectory.
        mujoco.mj_forward(model, data)
        mujoco.mj_forward(model, data)
        raw.initialize_time(raw.control_freq)
        try:
            raw._reset_internal()
        except RandomizationError:
            continue
        break
    raw.sim.forward()
    raw._obs_cache = {}
    # The hard reset gives the observables the new scene's sensors (they close over the rebuilt robots).
    for name, fresh in _fresh_observables(raw).items():
        observable = raw._observables[name]
        if name.endswith("_image"):
            observable._sensor = fresh._sensor  # set_sensor would render once just to learn the shape
        else:
            observable.set_sensor(fresh._sensor)
    on_sensors()
    raw.visualize(vis_settings={vis: False for vis in raw._visualizations})
    return raw._get_observations(force_update=True), ""


def _fresh_observables(raw: Any) -> dict[str, Any]:
    """`raw._setup_observables()` without its camera renders.

    Building an `Observable` calls its sensor once to learn the output shape; for a camera that is a full render
    (~0.1 s each) whose pixels are thrown away. A blank image of the right shape answers that call instead.
    """
    sim = raw.sim

    def blank(width: int | None = None, height: int | None = None, *, depth: bool = False, **_: Any) -> Any:
        img = np.zeros((height, width, 3), dtype=np.uint8)
        return (img, np.zeros((height, width), dtype=np.float32)) if depth else img

    sim.render = blank  # shadows MjSim.render for this one call
    try:
        return raw._setup_observables()
    finally:
        del sim.render


class OfficialRngCursor:
    """NumPy global-generator states before the reset of init state i in the official order (seed 0, i resets).

    `before(i, replay)` returns that state, calling `replay(k)` (the official loop's reset k) to advance from the
    latest known state
    when needed; `after(i)` records the state a reset from state i left, which is state i+1.
    """

    def __init__(self, seed: int) -> None:
        previous = np.random.get_state()
        np.random.seed(seed)
        self._states: dict[int, Any] = {0: np.random.get_state()}
        np.random.set_state(previous)
        self.replays = 0

    def before(self, index: int, replay: Callable[[int], None]) -> Any:
        if index not in self._states:
            known = max(k for k in self._states if k <= index)
            for k in range(known, index):
                np.random.set_state(self._states[k])
                replay(k)
                self.replays += 1
                self._states[k + 1] = np.random.get_state()
        return self._states[index]

    def after(self, index: int) -> None:
        self._states.setdefault(index + 1, np.random.get_state())


def state_key(init_state: np.ndarray) -> str:
    arr = np.ascontiguousarray(np.asarray(init_state, dtype=np.float64))
    return hashlib.blake2b(arr.tobytes(), digest_size=16).hexdigest()


def unknown_state_seed(init_state: np.ndarray) -> int:
    """Generator seed for an init state that is not one of the task's official ones (a fixed function of it)."""
    return int(state_key(init_state)[:8], 16)
