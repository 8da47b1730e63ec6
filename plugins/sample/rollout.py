"""The consequence ceiling (`selector=rollout`, privileged): simulate each candidate forward and keep one that works.

At a query it takes a snapshot of the simulator and of the backbone, executes candidate c, lets the policy continue
from there exactly as the episode loop would (the backbone's own chunks on the clean channel, the official action
handling, the same frames rendered), and comes back. The first candidate (in index order, candidate 0 first) whose
simulation ends in success is chosen, and from then on the guard is *committed*: every later query executes
candidate 0, which on a clean channel is the chunk the simulation itself got at that step, so the episode follows
the simulated path to the predicted success. A later query whose candidate 0 is not the chunk the simulation got
(a stressed channel, a backbone whose memory the snapshot missed) ends the commitment, and the search starts again.
Where no simulated candidate succeeds it executes candidate 0 and searches again at the next query.

So on a clean channel the ceiling never loses a pair the policy wins (candidate 0 is simulated first), and what it
wins is bounded by the proposals: it answers "is there, among these K candidates, one that leads to success?",
which the expert-nearest ceiling cannot. It reads the simulator and runs the policy on simulated futures, so it is
privileged and its simulations are not a deployment's cost; they are counted apart (`rollout_steps`,
`rollout_calls`, `rollout_s`), never in the episode's backbone queries. `rollouts` bounds the simulations per
episode; after that it executes candidate 0.

Under a stressed channel the simulation still continues on the clean channel (it does not know the stress), so
it is a model of the consequences there, not an exact prediction: every record says whether its prediction held.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext
from harness.interfaces.policy import as_chunk
from harness.pipeline.episode import OFFICIAL_BOUNDS, check_action


class Simulator:
    """Simulates a candidate chunk forward, the backbone continuing, and comes back; counts what that costs."""

    def __init__(self, budget: int) -> None:
        self.budget = int(budget)
        self.backbone: Any = None
        self.context: EpisodeContext | None = None
        self.cameras: tuple[str, ...] = ()
        self.backbone_privileged = False
        self.reset()

    def bind(self, backbone: Any, context: EpisodeContext) -> None:
        if backbone is None:
            raise RuntimeError("rollout: the guard was not shown the backbone (it must declare privileged access)")
        self.backbone = backbone
        self.context = context
        spec = backbone.spec()
        self.cameras = tuple(spec.cameras)
        self.backbone_privileged = bool(spec.privileged)  # what the loop shows it (the scripted expert reads the sim)
        self.reset()

    def reset(self) -> None:
        self.simulations = 0
        self.rollout_steps = 0
        self.rollout_calls = 0
        self.rollout_s = 0.0
        self.errors: list[str] = []  # simulations that raised (each counted as a failed candidate)

    @property
    def spent(self) -> bool:
        return self.simulations >= self.budget

    @staticmethod
    def task_of(obs: Any) -> Any:
        task = None if obs.privileged is None else obs.privileged.task
        if task is None:
            raise RuntimeError("rollout: the observation carries no task env to simulate in")
        return task

    def simulate(self, task: Any, first: np.ndarray, step: int) -> tuple[bool, int, dict[int, np.ndarray]]:
        """Execute `first`, then the backbone's chunks, from `step` until success or the step limit; then put the
        simulator and the backbone back. Returns (success, the step it ended at, the chunks the backbone gave)."""
        assert self.context is not None and self.backbone is not None
        started = time.perf_counter()
        self.simulations += 1
        max_steps = self.context.max_steps
        env_state, backbone_state = task.snapshot(), self.backbone.snapshot()
        seen: dict[int, np.ndarray] = {}
        queue: deque[np.ndarray] = deque(np.asarray(first, dtype=np.float64))
        t, success = step, False
        try:
            while t < max_steps:
                if not queue:
                    chunk = as_chunk(self.backbone.act(task.observation(t, self.cameras, self.backbone_privileged)),
                                     "rollout")
                    self.rollout_calls += 1
                    seen[t] = chunk
                    queue.extend(chunk)
                action, _ = check_action(queue.popleft(), OFFICIAL_BOUNDS)
                done = task.step(action, frames=self.cameras if not queue and t + 1 < max_steps else ())
                t += 1
                self.rollout_steps += 1
                if done:
                    success = True
                    break
        except Exception as exc:  # noqa: BLE001 - a simulated future that fails (a NaN action) is a failed candidate
            success = False
            self.errors.append(f"step {step}: {type(exc).__name__}: {exc}"[:300])
        finally:
            task.restore(env_state)
            self.backbone.restore(backbone_state)
            self.rollout_s += time.perf_counter() - started
        return success, t, seen

    def report(self) -> dict[str, Any]:
        return {"simulations": self.simulations, "rollout_steps": self.rollout_steps,
                "rollout_calls": self.rollout_calls, "rollout_s": round(self.rollout_s, 3), "budget": self.budget,
                "simulation_errors": self.errors[:5], "simulation_error_count": len(self.errors)}


def consequences(simulator: Simulator, candidates: np.ndarray, obs: Any) -> np.ndarray:
    """`label=rollout`: every candidate's simulated outcome (1 success, 0 failure; NaN once the budget is spent),
    the consequence label of a verifier's training data."""
    out = np.full(len(candidates), np.nan)
    task = simulator.task_of(obs)
    for i, candidate in enumerate(candidates):
        if simulator.spent:
            break
        out[i] = float(simulator.simulate(task, candidate, int(obs.step))[0])
    return out


class RolloutSelector:
    name = "rollout"
    privileged = True
    needs_images = False

    def __init__(self, budget: int) -> None:
        self.sim = Simulator(budget)
        self.last_detail: dict[str, Any] | None = None
        self.reset_episode()

    def bind(self, backbone: Any, context: EpisodeContext) -> None:
        self.sim.bind(backbone, context)
        self.reset_episode()

    def reset_episode(self) -> None:
        self.sim.reset()
        self.plan: dict[int, np.ndarray] | None = None  # the committed simulation's chunks by query step
        self.predicted: dict[str, Any] | None = None
        self.broken: list[int] = []  # steps where the delivered chunk left the committed plan

    def choose(self, ctx: Any, candidates: np.ndarray, rng: np.random.Generator, obs: Any) -> int:
        if self.sim.backbone is None:
            raise RuntimeError("selector rollout: the guard did not attach the backbone (it must declare privileged)")
        step = int(obs.step)
        if self.plan is not None:
            expected = self.plan.get(step)
            if expected is not None and np.array_equal(expected, candidates[0]):
                self.last_detail = {"rollout": "committed"}
                return 0
            self.broken.append(step)
            self.plan, self.predicted = None, None
        task = self.sim.task_of(obs)
        outcomes: list[list[Any]] = []
        for index, candidate in enumerate(candidates):
            if self.sim.spent:
                break
            success, end, seen = self.sim.simulate(task, candidate, step)
            outcomes.append([index, bool(success), end])
            if success:
                self.plan = seen
                self.predicted = {"at_step": step, "candidate": index, "success_step": end}
                self.last_detail = {"rollout": "found", "simulated": outcomes}
                return index
        self.last_detail = {"rollout": "none succeeds" if outcomes else "budget spent", "simulated": outcomes}
        return 0

    def report(self) -> dict[str, Any]:
        return self.sim.report() | {"prediction": self.predicted, "plan_left_at": self.broken}
