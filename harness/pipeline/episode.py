"""One episode, exactly as OpenVLA-OFT's LIBERO evaluation runs it.

1. `env.reset()`, then `set_init_state(init_states[i])` (the env is built once per task and reused);
2. sim stressors, if any, perturb the simulator (our addition; none by default);
3. 10 wait steps of the dummy action `[0,0,0,0,0,0,-1]`, not counted, their `done` ignored;
4. up to `max_steps` policy steps; the policy is queried when its action queue is empty and its chunk is executed
   open loop;
5. success = the `done` returned by `env.step` (the AND of the BDDL goal predicates); stop at the first success.

Any exception becomes an outcome with `error` set and `success=False`: a failure is data, never a gap.
"""

from __future__ import annotations

import hashlib
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.interfaces.backbone import ACTION_DIM, DUMMY_ACTION, BackboneSpec, EpisodeContext, Observation
from harness.interfaces.env import TaskEnv
from harness.interfaces.policy import BackboneLayer, EpisodeReports, Layer, Query
from harness.interfaces.stressor import SimStressor

WAIT_STEPS = 10  # OFT run_libero_eval.py: num_steps_wait = 10
ACTION_LOW = -1.0
ACTION_HIGH = 1.0
# "pass" (the official loop): an action outside [-1, 1] goes to robosuite unchanged, which clips it (the OSC
# controller's `scale_action` clips each arm axis, the gripper reads only the sign), and the record counts it.
# "fail" is an opt-in departure: the episode ends with `BadAction` at the first such action.
BOUNDS_POLICIES = ("pass", "fail")
OFFICIAL_BOUNDS = "pass"


class BadAction(Exception):
    """An action that must not reach the simulator (NaN/inf, wrong shape, out of bounds under `fail`)."""


@dataclass
class EpisodeOutcome:
    success: bool
    steps: int
    queries: int
    backbone_queries: int
    instruction_given: str | None
    error: dict[str, str] | None
    executed: np.ndarray
    actions_digest: str
    wall_s: float
    backbone_s: float
    out_of_bounds_actions: int
    channel_redraws: int = 0
    stress: list[dict[str, Any]] = field(default_factory=list)
    guard: dict[str, Any] | None = None
    proposals: list[tuple[int, int, np.ndarray]] = field(default_factory=list)


def actions_digest(executed: np.ndarray) -> str:
    """A digest of the executed actions: equal digests mean the same trajectory was commanded."""
    arr = np.ascontiguousarray(np.asarray(executed, dtype=np.float64).reshape(-1, ACTION_DIM))
    return hashlib.blake2b(arr.tobytes(), digest_size=16).hexdigest()


def check_action(action: Any, bounds: str) -> tuple[np.ndarray, bool]:
    """Return the action to send and whether it lies outside [-1, 1], or raise `BadAction` naming what is wrong.

    Non-finite actions fail under every policy: robosuite would carry the NaN into the simulator state."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (ACTION_DIM,):
        raise BadAction(f"action has shape {a.shape}; expected ({ACTION_DIM},)")
    if not np.all(np.isfinite(a)):
        raise BadAction(f"action is not finite: {np.array2string(a, precision=4)}")
    outside = (a < ACTION_LOW) | (a > ACTION_HIGH)
    if outside.any():
        if bounds == "fail":
            raise BadAction(
                f"action outside [-1, 1] on axes {np.flatnonzero(outside).tolist()}: "
                f"{np.array2string(a, precision=4)} (--action-bounds fail; the default `pass` hands it to robosuite, "
                f"which clips it, as the official loop does)"
            )
        return a, True
    return a, False


def run_episode(
    env: TaskEnv,
    policy: Layer,
    context: EpisodeContext,
    init_state: np.ndarray,
    instruction: str,
    spec: BackboneSpec,
    *,
    sim_stressors: Sequence[SimStressor] = (),
    extra_cameras: tuple[str, ...] = (),
    wait_steps: int = WAIT_STEPS,
    action_bounds: str = OFFICIAL_BOUNDS,
    on_frame: Callable[[int, dict[str, Any]], None] | None = None,
    on_step: Callable[[Observation, np.ndarray, np.ndarray | None], None] | None = None,
    video_camera: str = "agentview",
    render: str = "on-demand",
    privileged: bool | None = None,
) -> EpisodeOutcome:
    """Run one episode; never raises for anything that happens inside it.

    `on_step(observation, action, intended)`, when given, sees every policy step's clean observation (every camera
    in `spec.cameras + extra_cameras`, rendered at every step), the action then sent to the simulator, and the
    backbone's own action for that step (its chunk before any stress or guard layer; None where a layer changed the
    chunk's length, so that no action of the backbone's is the one for this step): the demonstration recorder's view.
    `privileged`: whether observations carry the simulator view (default: what the backbone's spec declares; the
    worker also asks for it for a guard that declares privileged access).
    """
    started = time.perf_counter()
    layers = policy.layers()
    backbone_layer = layers[-1]
    assert isinstance(backbone_layer, BackboneLayer)
    watched = any(layer.watches_steps for layer in layers)
    cameras = tuple(dict.fromkeys(spec.cameras + extra_cameras))
    every_step = render == "every-step" or on_frame is not None or on_step is not None
    privileged = spec.privileged if privileged is None else privileged
    executed: list[np.ndarray] = []
    steps = 0
    queries = 0
    out_of_bounds = 0
    success = False
    error: dict[str, str] | None = None
    at = Phase()

    def frames_for(query_next: bool) -> tuple[str, ...]:
        if every_step:
            return cameras + ((video_camera,) if on_frame is not None and video_camera not in cameras else ())
        return cameras if query_next else ()

    def step_obs(step: int) -> Observation:
        return env.observation(step, (), privileged)

    try:
        env.prepare(cameras=frames_for(True), every_step=every_step)
        begin(env, policy, context, init_state, instruction, sim_stressors, wait_steps, frames_for, at)
        queue: deque[np.ndarray] = deque()
        intended: deque[np.ndarray | None] = deque()  # in step with `queue`: the backbone's own action for each step
        while steps < max(context.max_steps, 0):
            seen: Observation | None = None
            if not queue:
                at.phase = "query"
                obs = seen = env.observation(steps, cameras, privileged)
                backbone_layer.loop_chunk = None
                chunk = policy.act(obs, Query(step=steps, number=0))
                queries += 1
                queue.extend(chunk)
                if on_step is not None:
                    own = backbone_layer.loop_chunk
                    intended.extend(own if own is not None and len(own) == len(chunk) else [None] * len(chunk))
            elif watched:
                obs = step_obs(steps)
            if on_step is not None and seen is None:
                seen = env.observation(steps, cameras, privileged)
            at.phase = "step"
            action = queue.popleft()
            if watched:
                action = policy.before_execute(action, obs)
            action, outside = check_action(action, action_bounds)
            out_of_bounds += int(outside)
            if on_step is not None:
                on_step(seen, action, intended.popleft())
            # No frames after the last step: no query will read them (a render is ~100 ms on a CPU).
            done = env.step(action, frames=frames_for(not queue and steps + 1 < context.max_steps))
            executed.append(action)
            steps += 1
            if on_frame is not None:
                on_frame(steps, {"frame": env.frame(video_camera), "step": steps})
            if watched:
                policy.observe(action, step_obs(steps))
            if done:
                success = True
                break
    except Exception as exc:  # noqa: BLE001 - a failure is data: it becomes the record's error
        success = False
        error = failure(exc, at.phase)
    if at.sim_handle is not None:
        restore_error = restore_sim(sim_stressors, at.sim_handle)
        if error is None and restore_error is not None:
            success, error = False, restore_error
    return outcome(layers, backbone_layer, sim_stressors, success=success, steps=steps, queries=queries,
                   error=error, executed=executed, started=started, out_of_bounds=out_of_bounds)


@dataclass
class Phase:
    """Where an episode is (what its error record names), and the simulator handle sim stressors edited."""

    phase: str = "reset"
    sim_handle: Any = None


def begin(env: TaskEnv, policy: Layer, context: EpisodeContext, init_state: np.ndarray, instruction: str,
          sim_stressors: Sequence[SimStressor], wait_steps: int, frames_for: Callable[[bool], tuple[str, ...]],
          at: Phase) -> None:
    """Steps 1-3 of the loop: reset to the init state, the sim stressors, the policy's reset, the wait steps."""
    env.reset(init_state, context.init_index)
    if sim_stressors:
        at.phase = "sim-stress"
        at.sim_handle = env.sim_handle()
        for s in sim_stressors:
            s.begin_episode(context)
            s.apply(at.sim_handle, s.rng("sim"))
        if any(s.changed for s in sim_stressors):
            # Only then: a refresh is not free of side effects (robosuite advances its sensors' clocks).
            env.refresh(())
    at.phase = "policy-reset"
    policy.reset(instruction, context)
    at.phase = "wait"
    for i in range(wait_steps):
        env.step(DUMMY_ACTION, frames=frames_for(i == wait_steps - 1))


def failure(exc: BaseException, phase: str) -> dict[str, str]:
    return {"type": type(exc).__name__, "message": str(exc)[:2000], "phase": phase, "where": _where(exc)}


def restore_sim(sim_stressors: Sequence[SimStressor], sim_handle: Any) -> dict[str, str] | None:
    """Undo the sim stressors' edits (the env serves the next episode too: they must not outlive this one,
    whatever reset does); the first failure's error, if any."""
    first = None
    for s in reversed(sim_stressors):
        try:
            s.restore(sim_handle)
        except Exception as exc:  # noqa: BLE001
            first = first or failure(exc, "sim-restore")
    return first


def outcome(layers: list[Layer], backbone_layer: BackboneLayer, sim_stressors: Sequence[SimStressor], *,
            success: bool, steps: int, queries: int, error: dict[str, str] | None, executed: list[np.ndarray],
            started: float, out_of_bounds: int) -> EpisodeOutcome:
    """The outcome of a finished episode, every layer's report in it."""
    reports = EpisodeReports()
    for layer in layers:
        layer.add_report(reports)
    reports.stress.extend(s.report() for s in sim_stressors)
    executed_arr = np.array(executed, dtype=np.float64).reshape(-1, ACTION_DIM)
    return EpisodeOutcome(
        success=success,
        steps=steps,
        queries=queries,
        backbone_queries=backbone_layer.queries,
        instruction_given=backbone_layer.instruction_given,
        error=error,
        executed=executed_arr,
        actions_digest=actions_digest(executed_arr),
        wall_s=time.perf_counter() - started,
        backbone_s=backbone_layer.backbone_seconds,
        out_of_bounds_actions=out_of_bounds,
        channel_redraws=backbone_layer.redraws,
        stress=reports.stress,
        guard=reports.guard,
        proposals=list(backbone_layer.proposals),
    )


def _where(exc: BaseException) -> str:
    """The innermost frame of the traceback outside the harness core: which component raised."""
    frames = traceback.extract_tb(exc.__traceback__)
    for frame in reversed(frames):
        path = frame.filename.replace("\\", "/")
        if "/harness/pipeline/episode.py" in path or "/harness/interfaces/policy.py" in path:
            continue
        return f"{path.rsplit('/', 2)[-2]}/{path.rsplit('/', 1)[-1]}:{frame.lineno} in {frame.name}"
    if frames:
        return f"{frames[-1].name}:{frames[-1].lineno}"
    return ""
