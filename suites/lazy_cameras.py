"""On-demand camera rendering for robosuite, bit-identical to rendering at every step.

How robosuite takes a frame: each camera is an `Observable` with a sampling timer (20 Hz). Inside `env.step` the
simulator advances 25 substeps of 2 ms, and after each substep every observable's timer advances; the camera's
sensor renders at the first substep of each sampling period (`Observable.update`). The frame `env.step` returns is
therefore a render of the state at that substep (23 of 25 after a reset), not of the post-step state, and switching
the observable off (`enabled=False`) resets its timer, so later frames are taken at other substeps.

What this module does instead: the observables stay enabled, so their timers run exactly as in the official loop,
but each camera's sensor is replaced by a stand-in that renders only when the frame will be read. Before every
step we replay the timer arithmetic (the same floating-point operations, on a copy of the timer state) to know how
many times each camera will sample during this step and during the next one. At the last sample of the step:
- the camera is wanted for this step's observation: render, right there, at the very substep the official loop
  renders at;
- it is not wanted, and the next step takes no sample of its own (so the next observation would still carry this
  frame): keep a copy of the simulator data (`MjData`) and render from it later if that frame is asked for;
- otherwise: return a blank placeholder and remember that the observation carries no real frame.

Nothing is silent: if robosuite samples a camera a different number of times than predicted, the step raises
(the episode records the error), and reading a camera that was not rendered raises too.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

RENDERED = "rendered"
PENDING = "pending"  # a copy of MjData at the sampling substep waits to be rendered
BLANK = "blank"


def predict_samples(observable: Any, substeps: int, dt: float, *, after_forced: bool = False) -> list[int]:
    """Substeps (0-based) at which `observable` will take a sample during the next `substeps` timer updates.

    Mirrors `robosuite.utils.observables.Observable.update` (robosuite 1.4.0) operation for operation, on a copy
    of the timer. With `after_forced`, the observable is in the middle of a forced update: its clock has advanced
    but the forced sample's bookkeeping has not happened yet.
    """
    if not observable._enabled:
        return []
    period = observable._sampling_timestep
    delay = observable._current_delay
    t = observable._time_since_last_sample
    sampled = observable._sampled
    if after_forced:
        sampled = True
        if t >= period:
            t %= period
            sampled = False
    out = []
    for i in range(substeps):
        t += dt
        if not sampled and period - delay >= t:
            out.append(i)
            sampled = True
        if t >= period:
            if not sampled:
                out.append(i)
            t %= period
            sampled = False
    return out


@dataclass
class _Plan:
    expected: int
    last_action: str  # "render" | "snapshot" | "skip"


class OnDemandCameras:
    """Stand-in sensors for the camera observables of one robosuite env.

    `official=True` puts robosuite's own sensors back (every sample rendered, as the official loop does).
    """

    def __init__(self, raw_env: Any, cameras: Iterable[str], size: int) -> None:
        from robosuite.utils.observables import NO_DELAY

        self.raw = raw_env
        self.cameras = tuple(cameras)
        self.names = {cam: f"{cam}_image" for cam in self.cameras}
        self.official = False
        self.placeholder = np.zeros((size, size, 3), dtype=np.uint8)
        self.substeps = int(raw_env.control_timestep / raw_env.model_timestep)  # as robosuite's step loop
        self.dt = raw_env.model_timestep
        self.state = {cam: BLANK for cam in self.cameras}
        self.renders = 0  # real renders done (for benchmarks and tests)
        self.render_s = 0.0  # time spent in them
        self._no_delay = NO_DELAY
        self._originals: dict[str, Callable] = {}
        self._pending: dict[str, Any] = {}
        self._plan: dict[str, _Plan] = {}
        self._calls: dict[str, int] = {}
        self._in_step = False
        self._force_wanted: tuple[str, ...] = ()
        self._mismatch: str | None = None

    # -- installation ----------------------------------------------------------------------------------------------
    def install(self) -> None:
        """Put our sensors (or, in official mode, robosuite's) on the camera observables.

        Must run after every reset that rebuilds the observables' sensors (robosuite's hard reset does). The sensor
        is assigned directly: robosuite's `set_sensor` would call it once to learn its shape, i.e. render.
        """
        for cam, name in self.names.items():
            obs = self.raw._observables[name]
            sensor = obs._sensor
            original = getattr(sensor, "_rcrm_original", sensor)
            self._originals[cam] = original
            if self.official:
                obs._sensor = original
                continue
            if obs._delayer is not self._no_delay:
                raise RuntimeError(f"camera observable {name} has a delayer; on-demand rendering cannot predict it")
            obs._sensor = self._stand_in(cam, original)

    def _stand_in(self, cam: str, original: Callable) -> Callable:
        def sensor(obs_cache: dict) -> np.ndarray:
            return self._on_sample(cam, original, obs_cache)

        sensor.__modality__ = original.__modality__  # robosuite reads the modality off the sensor
        sensor._rcrm_original = original
        return sensor

    # -- the sensor ------------------------------------------------------------------------------------------------
    def _on_sample(self, cam: str, original: Callable, obs_cache: dict) -> np.ndarray:
        if self._in_step:
            i = self._calls[cam]
            self._calls[cam] = i + 1
            plan = self._plan[cam]
            if i == plan.expected - 1:
                action = plan.last_action
            elif i < plan.expected - 1:
                action = "skip"
            else:
                self._mismatch = f"{cam} sampled more often than predicted ({i + 1} > {plan.expected})"
                action = "render" if plan.last_action == "render" else "snapshot"
        else:
            # A forced update (reset, set_init_state, refresh): no step plan; look one step ahead from here.
            obs = self.raw._observables[self.names[cam]]
            ahead = predict_samples(obs, self.substeps, self.dt, after_forced=True)
            action = "render" if cam in self._force_wanted else ("skip" if ahead else "snapshot")
        if action == "render":
            self.state[cam] = RENDERED
            self._pending.pop(cam, None)
            self.renders += 1
            started = time.perf_counter()
            try:
                return original(obs_cache)
            finally:
                self.render_s += time.perf_counter() - started
        if action == "snapshot":
            self.state[cam] = PENDING
            self._pending[cam] = copy.copy(self.raw.sim.data._data)
        else:
            self.state[cam] = BLANK
            self._pending.pop(cam, None)
        return self.placeholder

    # -- around env.step -------------------------------------------------------------------------------------------
    def begin_step(self, wanted: tuple[str, ...]) -> None:
        if self.official:
            return
        for cam, name in self.names.items():
            obs = self.raw._observables[name]
            both = predict_samples(obs, 2 * self.substeps, self.dt)
            this = [s for s in both if s < self.substeps]
            following = [s for s in both if s >= self.substeps]
            if cam in wanted:
                last = "render"
            else:
                last = "skip" if following else "snapshot"
            self._plan[cam] = _Plan(expected=len(this), last_action=last)
            self._calls[cam] = 0
        self._mismatch = None
        self._in_step = True

    def end_step(self, obs: dict[str, Any], wanted: tuple[str, ...]) -> None:
        """Check the prediction held and materialise any wanted frame that waits in a snapshot."""
        if self.official:
            for cam in self.cameras:
                self.state[cam] = RENDERED
            return
        self._in_step = False
        for cam in self.cameras:
            if self._calls[cam] != self._plan[cam].expected and self._mismatch is None:
                self._mismatch = f"{cam} sampled {self._calls[cam]} times, predicted {self._plan[cam].expected}"
        if self._mismatch:
            raise RuntimeError(f"on-demand rendering lost sync with robosuite's camera timers: {self._mismatch}")
        self.materialise(obs, wanted)

    def forced(self, wanted: tuple[str, ...]) -> "_Forced":
        """Context for a forced observation update (reset, refresh): render `wanted` at the current state."""
        return _Forced(self, wanted)

    # -- frames ----------------------------------------------------------------------------------------------------
    def materialise(self, obs: dict[str, Any], wanted: Iterable[str]) -> None:
        for cam in wanted:
            if self.state[cam] == RENDERED:
                continue
            if self.state[cam] != PENDING:
                raise RuntimeError(f"camera {cam} was not sampled at a substep anyone asked for")
            frame = self._render_from(cam, self._pending.pop(cam))
            name = self.names[cam]
            observable = self.raw._observables[name]
            observable._current_observed_value = frame
            self.raw._obs_cache[name] = np.array(frame)
            if name in obs:
                obs[name] = observable.obs
            self.state[cam] = RENDERED

    def _render_from(self, cam: str, data: Any) -> np.ndarray:
        """Render `cam` as robosuite's sensor would have, from a saved copy of the simulator data."""
        ctx = self.raw.sim._render_context_offscreen
        observable = self.raw._observables[self.names[cam]]
        live = ctx.data
        ctx.data = SimpleNamespace(_data=data)  # robosuite's render context reads `self.data._data`
        started = time.perf_counter()
        try:
            raw = self._originals[cam]({})
        finally:
            ctx.data = live
            self.render_s += time.perf_counter() - started
        self.renders += 1
        return np.array(observable._filter(observable._corrupter(raw)))

    def has_frame(self, cam: str) -> bool:
        return self.official or self.state.get(cam) == RENDERED


class _Forced:
    def __init__(self, cams: OnDemandCameras, wanted: tuple[str, ...]) -> None:
        self.cams = cams
        self.wanted = wanted

    def __enter__(self) -> None:
        self.cams._force_wanted = self.wanted

    def __exit__(self, *exc: object) -> None:
        self.cams._force_wanted = ()
        if self.cams.official:
            for cam in self.cams.cameras:
                self.cams.state[cam] = RENDERED
