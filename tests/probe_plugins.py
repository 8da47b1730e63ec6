"""Guards and backbones that look at what they are handed, loaded with `--plugin tests.probe_plugins`.

`test-peek` reads every observation it is given for a way to the simulator (`obs.privileged`, and any attribute of
the observation holding an env or MuJoCo object) and reports what it found; `test-peek-privileged` is the same guard
declaring `privileged = True`, which is handed the simulator (so the probe can say yes). `test-dice` is a stochastic
backbone whose every call draws a fresh chunk; `test-dice-fixed` the same draws declared deterministic.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation
from harness.interfaces.guard import Guard
from harness.interfaces.hookspecs import hookimpl
from harness.infra.rng import keyed_generator


def reaches_simulator(obs: Observation) -> bool:
    if obs.privileged is not None:
        return True
    for value in (obs.images, obs.proprio, obs.robot, obs.step):
        if any(hasattr(v, "sim") or type(v).__module__.startswith(("mujoco", "robosuite", "libero"))
               for v in ([value] + list(value.values() if isinstance(value, dict) else []))):
            return True
    return False


class Peek(Guard):
    name = "test-peek"
    version = "1.0"
    summary = "test probe: counts observations that lead to the simulator"

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.looked = 0
        self.reached = 0

    def _look(self, obs: Observation) -> None:
        self.looked += 1
        self.reached += int(reaches_simulator(obs))

    def review(self, chunk, obs, requery):
        self._look(obs)
        return chunk

    def before_execute(self, action, obs):
        self._look(obs)
        return action

    def observe(self, action, obs):
        self._look(obs)

    def report(self) -> dict[str, Any]:
        return {"looked": self.looked, "reached_simulator": self.reached, "interventions": 0, "extra_queries": 0}


class PeekPrivileged(Peek):
    name = "test-peek-privileged"
    summary = "test probe declaring privileged access"
    privileged = True


class Dice(Backbone):
    """Chunks of small random moves, a fresh draw on every call (keyed by the episode and the call number)."""

    name = "test-dice"
    version = "1.0"
    summary = "test double: a sampling backbone"
    stochastic = True

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=4, cameras=(), privileged=False, proprio=True)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.context = context
        self.calls = 0

    def act(self, obs: Observation) -> np.ndarray:
        self.calls += 1
        g = keyed_generator("dice", self.context.task_id, self.context.init_index, self.calls)
        chunk = g.uniform(-0.3, 0.3, size=(4, 7))
        chunk[:, 6] = -1.0
        return chunk


class DiceFixed(Dice):
    name = "test-dice-fixed"
    summary = "test double: the same draws, declared deterministic"
    stochastic = False


class AlwaysRequery(Guard):
    """Asks for two more chunks at every query and keeps the loop's: only what re-queries cost is of interest."""

    name = "test-requery"
    version = "1.0"
    summary = "test probe: two re-queries per query"

    def review(self, chunk, obs, requery):
        self.seen = [requery(), requery()]
        return chunk


@hookimpl
def register_guards(register) -> None:
    for cls in (Peek, PeekPrivileged, AlwaysRequery):
        register(cls)


@hookimpl
def register_backbones(register) -> None:
    for cls in (Dice, DiceFixed):
        register(cls)
