"""One LIBERO task environment, built exactly as OpenVLA-OFT's evaluation builds it, behind `harness.interfaces.env.TaskEnv`.

Two things make it fast without changing a single bit of what a backbone receives (see `tests/test_render.py`):
- cameras are rendered on demand (`harness.suites.lazy_cameras`): only the cameras someone will read, only at the steps
  whose observation is read, at the very simulator substep robosuite renders at;
- the reset is the official hard reset without the model recompilation and GL context rebuild
  (`harness.suites.libero_reset.fast_reset`), with every model field restored from a snapshot so sim stressors' edits end
  with their episode, and with NumPy's global generator put where the official loop would have it for this init
  state (LIBERO draws fixture placements from it at every reset).

`prepare(every_step=True)` (`--render every-step`, videos) switches back to robosuite's own sensors, which render
both cameras at every sample; `reset_mode="hard"` uses robosuite's own reset. Both exist for audits.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.backbone import CAMERAS, Observation, PrivilegedView
from harness.infra.init_source import FreshPlacement
from harness.infra.proprio import proprio_from_robot
from harness.suites import sim_snapshot
from harness.suites.lazy_cameras import OnDemandCameras
from harness.suites.libero_reset import (
    RESET_MODES,
    OfficialRngCursor,
    construct,
    fast_reset,
    official_reset,
    state_key,
    unknown_state_seed,
)

CAMERA_SIZE = 256  # OFT: OffScreenRenderEnv(camera_heights=256, camera_widths=256)
ENV_SEED = 0  # OFT calls env.seed(0) once per env (it only seeds NumPy's global generator)
RESET_ENV = "RCRM_HARNESS_RESET"  # "hard" forces robosuite's own reset (audits)
ROBOT_KEYS = (
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_gripper_qvel",
    "robot0_joint_pos",
    "robot0_joint_vel",
)


@dataclass
class SimHandle:
    """What a sim stressor may touch: robosuite's env and MuJoCo's model and data.

    Edits to the model last until the end of the episode: the next reset restores every model field (a hard reset
    follows an edit of textures or meshes, which live in the GL context too).
    """

    env: Any
    model: Any  # mujoco.MjModel
    data: Any  # mujoco.MjData

    @property
    def sim(self) -> Any:
        return self.env.sim


class LiberoTaskEnv:
    """`OffScreenRenderEnv` for one BDDL task, reused across that task's init states and both arms."""

    def __init__(
        self,
        bddl_file: str,
        camera_size: int = CAMERA_SIZE,
        init_states: np.ndarray | None = None,
        reset_mode: str | None = None,
        official_states: np.ndarray | None = None,
    ) -> None:
        reset_mode = reset_mode or os.environ.get(RESET_ENV) or "fast"
        if reset_mode not in RESET_MODES:
            raise ValueError(f"reset_mode {reset_mode!r}: expected one of {RESET_MODES}")
        self.reset_mode = reset_mode
        self._env, self._pristine, self._xml = construct(bddl_file, camera_size)
        self._env.seed(ENV_SEED)
        self.constructions = 1
        self.hard_resets = 0  # official resets done (reset_mode="hard", or a fallback from the fast one)
        self.fast_resets = 0
        self.last_fallback = ""
        self.step_s = 0.0  # time in step() (renders included: see `cameras.render_s`), for the benchmark's floor
        self.camera_size = camera_size
        self.cameras = OnDemandCameras(self._env.env, CAMERAS, camera_size)
        self.cameras.install()
        self._property_samplers = list(self._env.env.object_property_initializers)  # those of one _load_model
        self._rng = OfficialRngCursor(ENV_SEED)
        self._index = {} if init_states is None else {state_key(s): i for i, s in enumerate(init_states)}
        # A fresh placement must not be one of these (disjoint from the official states by check, not by hope).
        self._official = {} if official_states is None else {state_key(s): i for i, s in enumerate(official_states)}
        self._obs: dict[str, Any] = {}
        self.goal_state = [list(map(str, g)) for g in self._env.env.parsed_problem["goal_state"]]

    # -- camera control ------------------------------------------------------------------------------------------
    def prepare(self, cameras: tuple[str, ...], every_step: bool) -> None:
        """Called before each episode: `every_step` renders every camera at every sample, as the official loop."""
        if every_step != self.cameras.official:
            self.cameras.official = every_step
            self.cameras.install()

    @property
    def cameras_on(self) -> bool:
        return self.cameras.official

    @property
    def renders(self) -> int:
        return self.cameras.renders

    # -- reset -----------------------------------------------------------------------------------------------------
    def _reset_scene(self, resets_before: int = 0) -> None:
        """One reset (fast when it can be exact, else official), leaving camera sensors installed.

        `resets_before`: how many resets the official loop has done on its env before this one. LIBERO's
        `_load_model` appends the scene's property samplers (drawer and stove joints) to a list it never clears, and
        every reset draws once per entry from NumPy's global generator before it draws the fixture placement; so
        the official loop's episode i draws (i + 2) times as many and we give the list that length too.
        """
        self._env.env.object_property_initializers = self._property_samplers * (resets_before + 1)
        if self.reset_mode == "fast":
            obs, why = fast_reset(self._env, self._pristine, self._xml, self.cameras.install)
            if obs is not None:
                self.fast_resets += 1
                return
            self.last_fallback = why
        self._pristine.fingerprints = None  # a fresh model: nothing to compare against
        official_reset(self._env)
        self.hard_resets += 1
        self.cameras.install()

    def reset(self, init_state: np.ndarray | FreshPlacement, init_index: int | None = None) -> None:
        """`env.reset()` + `set_init_state`, with the generator state of the official order for `init_index`.

        Without `init_index` the state is looked up among `init_states` given at construction; a state that is
        not an official one gets a generator seeded from its own digest. A `FreshPlacement` is LIBERO's own
        reset (objects and fixtures sampled from the BDDL regions) under its seed, then `set_init_state` of the
        state it produced, as the official loop sets an official one.
        """
        if isinstance(init_state, FreshPlacement):
            np.random.seed(init_state.seed)
            self._reset_scene(0)
            state = self.state()
            if state_key(state) in self._official:
                raise RuntimeError(f"fresh placement {init_state.index} equals official init state "
                                   f"{self._official[state_key(state)]}")
            with self.cameras.forced(()):
                self._obs = self._env.set_init_state(state)
            return
        index = init_index if init_index is not None else self._index.get(state_key(init_state))
        if index is None:
            np.random.seed(unknown_state_seed(init_state))
        else:
            np.random.set_state(self._rng.before(index, self._reset_scene))
        self._reset_scene(index or 0)
        if index is not None:
            self._rng.after(index)
        with self.cameras.forced(()):
            self._obs = self._env.set_init_state(init_state)

    # -- TaskEnv -------------------------------------------------------------------------------------------------
    def step(self, action: np.ndarray, frames: tuple[str, ...] = ()) -> bool:
        started = time.perf_counter()
        self.cameras.begin_step(frames)
        obs, _reward, done, _info = self._env.step(np.asarray(action, dtype=np.float64).tolist())
        self.cameras.end_step(obs, frames)
        self._obs = obs
        self.step_s += time.perf_counter() - started
        return bool(done)

    def observation(self, step: int, cameras: tuple[str, ...], privileged: bool) -> Observation:
        obs = self._obs
        images = {}
        for cam in cameras:
            frame = obs.get(f"{cam}_image")
            if frame is None or not self.cameras.has_frame(cam):
                raise RuntimeError(f"camera {cam} was not rendered at step {step}")
            images[cam] = np.ascontiguousarray(frame[::-1, ::-1])
        robot = {k: np.array(obs[k]) for k in ROBOT_KEYS if k in obs}
        view = None
        if privileged:
            raw = {k: np.array(v) for k, v in obs.items() if not k.endswith("_image")}
            view = PrivilegedView(raw_obs=raw, goal_state=self.goal_state, env=self._env, task=self)
        return Observation(images=images, proprio=proprio_from_robot(robot), robot=robot, step=step, privileged=view)

    def frame(self, camera: str) -> np.ndarray | None:
        """The latest raw frame of `camera` rotated like backbone inputs, or None when it was not rendered."""
        frame = self._obs.get(f"{camera}_image")
        if frame is None or not self.cameras.has_frame(camera):
            return None
        return np.ascontiguousarray(frame[::-1, ::-1])

    def sim_handle(self) -> SimHandle:
        sim = self._env.env.sim
        # Fingerprint textures and meshes before anyone may edit them; the next reset checks them.
        self._pristine.arm(sim.model._model)
        return SimHandle(env=self._env.env, model=sim.model._model, data=sim.data._data)

    def refresh(self, frames: tuple[str, ...] = ()) -> None:
        """Recompute derived quantities and observations after a sim stressor changed the state or model.

        The sensors' sampling clocks are put back afterwards: robosuite's forced update advances every observable's
        timer by one substep, which would shift every later sample (proprio, frames) against an unstressed episode,
        so a camera shift would change a proprio-only backbone's trajectory.
        """
        env = self._env.env
        env.sim.forward()
        clocks = [(o, o._time_since_last_sample, o._sampled, o._current_delay) for o in env._observables.values()]
        with self.cameras.forced(tuple(frames)):
            self._obs = self._env.regenerate_obs_from_state(self.state())
        for o, elapsed, sampled, delay in clocks:
            o._time_since_last_sample, o._sampled, o._current_delay = elapsed, sampled, delay

    def state(self) -> np.ndarray:
        return np.array(self._env.get_sim_state())

    def snapshot(self) -> Any:
        """Everything the next steps depend on (`harness.suites.sim_snapshot`), for `restore`: a privileged guard
        simulates candidates forward and comes back. The env's timing counters are not part of it."""
        sim = self._env.env.sim
        return (sim_snapshot.take(sim.model._model, sim.data._data, [self._env, self.cameras]), dict(self._obs))

    def restore(self, snapshot: Any) -> None:
        """Back to the state `snapshot()` saved, exactly: the steps that follow are those that would have followed
        it. The renders done since still count in `renders` (they were paid for)."""
        saved, obs = snapshot
        renders, render_s, step_s = self.cameras.renders, self.cameras.render_s, self.step_s
        sim = self._env.env.sim
        sim_snapshot.restore(sim.model._model, sim.data._data, saved)
        self._obs = dict(obs)
        self.cameras.renders, self.cameras.render_s, self.step_s = renders, render_s, step_s

    def raw_env(self) -> Any:
        """LIBERO's `OffScreenRenderEnv` (tests and benchmarks)."""
        return self._env

    def close(self) -> None:
        try:
            self._env.close()
        except Exception:  # noqa: BLE001 - closing a GL context at teardown may raise; nothing depends on it
            pass
