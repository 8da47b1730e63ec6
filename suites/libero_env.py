"""One LIBERO task environment, built exactly as OpenVLA-OFT's evaluation builds it, behind `harness.env.TaskEnv`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.backbone import CAMERAS, Observation, PrivilegedView
from harness.proprio import proprio_from_robot

CAMERA_SIZE = 256  # OFT: OffScreenRenderEnv(camera_heights=256, camera_widths=256)
ENV_SEED = 0  # OFT calls env.seed(0) once per env (it only seeds NumPy's global generator)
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
    """What a sim stressor may touch: robosuite's env and MuJoCo's model and data."""

    env: Any
    model: Any  # mujoco.MjModel
    data: Any  # mujoco.MjData

    @property
    def sim(self) -> Any:
        return self.env.sim


class LiberoTaskEnv:
    """`OffScreenRenderEnv` for one BDDL task, reused across that task's episodes.

    Camera observables are switched off for whole episodes in which nobody reads a frame; robosuite's physics does
    not depend on rendering, so a privileged or blind backbone gets the same trajectory without paying ~94% of the
    step cost for frames nobody looks at.
    """

    def __init__(self, bddl_file: str, camera_size: int = CAMERA_SIZE) -> None:
        from libero.libero.envs import OffScreenRenderEnv

        self._env = OffScreenRenderEnv(
            bddl_file_name=bddl_file, camera_heights=camera_size, camera_widths=camera_size
        )
        self._env.seed(ENV_SEED)
        self.constructions = 1
        self.camera_size = camera_size
        self._cameras_on = True
        self._obs: dict[str, Any] = {}
        self.goal_state = [list(map(str, g)) for g in self._env.env.parsed_problem["goal_state"]]

    # -- camera control ------------------------------------------------------------------------------------------
    def set_cameras(self, on: bool) -> None:
        """Render both cameras at every step (official) or none; applies from the next reset."""
        if on == self._cameras_on:
            return
        for cam in CAMERAS:
            self._env.env.modify_observable(f"{cam}_image", "enabled", on)
        self._cameras_on = on

    def prepare(self, cameras: tuple[str, ...], every_step: bool) -> None:
        """Called before each episode with the cameras anyone will read in it."""
        self.set_cameras(bool(cameras) or every_step)

    @property
    def cameras_on(self) -> bool:
        return self._cameras_on

    # -- TaskEnv -------------------------------------------------------------------------------------------------
    def reset(self, init_state: np.ndarray) -> None:
        self._env.reset()
        self._obs = self._env.set_init_state(init_state)

    def step(self, action: np.ndarray, frames: tuple[str, ...] = ()) -> bool:
        if frames and not self._cameras_on:
            raise RuntimeError(f"frames {frames} requested with cameras off")
        obs, _reward, done, _info = self._env.step(np.asarray(action, dtype=np.float64).tolist())
        self._obs = obs
        return bool(done)

    def observation(self, step: int, cameras: tuple[str, ...], privileged: bool) -> Observation:
        obs = self._obs
        images = {}
        for cam in cameras:
            frame = obs.get(f"{cam}_image")
            if frame is None:
                raise RuntimeError(f"camera {cam} was not rendered at step {step}")
            images[cam] = np.ascontiguousarray(frame[::-1, ::-1])
        robot = {k: np.array(obs[k]) for k in ROBOT_KEYS if k in obs}
        view = None
        if privileged:
            raw = {k: np.array(v) for k, v in obs.items() if not k.endswith("_image")}
            view = PrivilegedView(raw_obs=raw, goal_state=self.goal_state, env=self._env)
        return Observation(images=images, proprio=proprio_from_robot(robot), robot=robot, step=step, privileged=view)

    def frame(self, camera: str) -> np.ndarray | None:
        """The latest raw frame of `camera` rotated like backbone inputs, or None when it was not rendered."""
        frame = self._obs.get(f"{camera}_image")
        return None if frame is None else np.ascontiguousarray(frame[::-1, ::-1])

    def sim_handle(self) -> SimHandle:
        sim = self._env.env.sim
        return SimHandle(env=self._env.env, model=sim.model._model, data=sim.data._data)

    def refresh(self, frames: tuple[str, ...] = ()) -> None:
        """Recompute derived quantities and observations after a sim stressor changed the state or model."""
        env = self._env.env
        env.sim.forward()
        self._obs = self._env.regenerate_obs_from_state(self.state())

    def state(self) -> np.ndarray:
        return np.array(self._env.get_sim_state())

    def close(self) -> None:
        try:
            self._env.close()
        except Exception:  # noqa: BLE001 - closing a GL context at teardown may raise; nothing depends on it
            pass
