"""Stressor base classes: one per channel, one method each.

A stressor perturbs exactly one channel and knows nothing of the backbone or the guard:

| channel       | base class            | method                                   | when                          |
|---------------|-----------------------|------------------------------------------|-------------------------------|
| `instruction` | `InstructionStressor` | `instruction(text, rng) -> str`           | once per episode, at reset    |
| `observation` | `ObservationStressor` | `observation(obs, rng, query) -> Observation` | at every backbone query   |
| `action`      | `ActionStressor`      | `action(chunk, rng, query) -> chunk`      | every chunk leaving the backbone, before the guard |
| `sim`         | `SimStressor`         | `apply(sim, rng) -> None`                 | after `set_init_state`, before the wait steps |

The base owns the plumbing: `rng` is a counter-based generator keyed by (run seed, suite, task, scene (the init
index, or a fresh placement's token: `EpisodeContext.scene`), stressor name, step, query number), so both arms of a pair see the same draw at every (step, query) they share;
`query` (`harness.interfaces.policy.Query`: the policy step and the query's number at that step, 0 = the loop's own) says where
the call happens; `self.note(event, step)` counts what the stressor did, and the counts land in the episode record.
Sim stressors write model fields through `set_model` so that `restore()` undoes them when the episode ends.

Example, a complete third-party stressor:

    @dataclass(frozen=True)
    class FlipParams:
        p: float = param(0.1, lo=0.0, hi=1.0, help="probability a gripper command is flipped")

    class GripperFlip(ActionStressor):
        name = "my-flip"
        version = "1.0"
        summary = "flips gripper commands"
        Params = FlipParams
        severities = {0: {"p": 0.0}, 1: {"p": 0.05}, 2: {"p": 0.1}, 3: {"p": 0.2}, 4: {"p": 0.3}, 5: {"p": 0.5}}

        def action(self, chunk, rng, query):
            flip = rng.random(len(chunk)) < self.params.p
            out = chunk.copy()
            out[flip, 6] *= -1
            for i in np.flatnonzero(flip):
                self.note("flipped", query.step + int(i))
            return out

A stressor written to the first interface, `action(chunk, rng)` / `observation(obs, rng)` reading `self.query`,
still works: the base sees the two-argument method and sets `self.query` before calling it.

What a stressor changes, in the inputs of `harness.interfaces.reach` (`camera`, `camera:<name>`, `proprio`, `instruction`,
`sim` for the world, `action`), is declared by the class attribute `touches` or, when it depends on the parameters,
by overriding the class method `changes(params)`. The instruction and action bases declare their channel; an
observation or sim stressor that declares nothing is "unknown" to `run` and `list`, never "does not reach".

Severity 0 must leave the channel untouched (the registry checks the table has levels 0..5, and tests check that
severity 0 gives the same records as no stress at all).
"""

from __future__ import annotations

import abc
import inspect
from collections import Counter
from typing import Any, ClassVar

import numpy as np

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.interfaces.params import NoParams, as_dict
from harness.interfaces.policy import Query
from harness.infra.rng import keyed_generator

CHANNELS = ("instruction", "observation", "action", "sim")
SEVERITIES = range(0, 6)


def severity_table(**columns: tuple[Any, ...]) -> dict[int, dict[str, Any]]:
    """A severity table from one tuple of six values (levels 0..5) per parameter:
    `severity_table(p=(0, 0.05, 0.1, 0.2, 0.3, 0.5))` -> `{0: {"p": 0}, 1: {"p": 0.05}, ...}`."""
    for key, values in columns.items():
        if len(values) != len(SEVERITIES):
            raise ValueError(f"severity_table: {key} needs {len(SEVERITIES)} values (levels 0..5), got {len(values)}")
    return {level: {key: values[level] for key, values in columns.items()} for level in SEVERITIES}


class Stressor(abc.ABC):
    """Common base. Subclass one of the channel bases below, not this one."""

    name: ClassVar[str]
    version: ClassVar[str]
    summary: ClassVar[str] = ""
    channel: ClassVar[str]
    Params: ClassVar[type] = NoParams
    # severity -> parameter values; 0 must be the identity. Documented in `rcrm-harness list`.
    severities: ClassVar[dict[int, dict[str, Any]]] = {}
    default_severity: ClassVar[int] = 3
    # What it changes (`harness.interfaces.reach.INPUTS`); None = undeclared. Override `changes` when it depends on params.
    touches: ClassVar[frozenset[str] | None] = None

    @classmethod
    def changes(cls, params: Any) -> frozenset[str] | None:
        """The inputs this stressor changes with these parameters (default: `touches`)."""
        return cls.touches

    # True for a class whose channel method has the first, two-argument form (it reads `self.query`).
    legacy_query: ClassVar[bool] = False

    def __init__(self, params: Any, severity: int | None = None, run_seed: int = 0) -> None:
        self.params = params
        self.severity = severity
        self.run_seed = run_seed
        self.context: EpisodeContext | None = None
        if self.legacy_query:
            self.query = Query(step=0)
        self._events: Counter[str] = Counter()
        self._event_steps: dict[str, list[int]] = {}
        # False while the base replays a draw for another view of the same reading (not a new event).
        self._counting = True

    # --- plumbing owned by the base -------------------------------------------------------------------------
    def begin_episode(self, context: EpisodeContext) -> None:
        """Called before each episode; resets counters and per-episode state (override `reset_state`)."""
        self.context = context
        self._events = Counter()
        self._event_steps = {}
        self.reset_state()

    def reset_state(self) -> None:
        """Per-episode state of stateful stressors (a delay line, a last action)."""

    def rng(self, *extra: int | str) -> np.random.Generator:
        """The keyed generator for this episode and `extra` (step, query number, or a label)."""
        ctx = self.context
        if ctx is None:
            raise RuntimeError("begin_episode() was not called")
        return keyed_generator(self.run_seed, ctx.suite, ctx.task_id, ctx.scene, self.name, *extra)

    def note(self, event: str, step: int | None = None) -> None:
        """Count one thing this stressor did (and at which step), for the record."""
        if not self._counting:
            return
        self._events[event] += 1
        if step is not None:
            steps = self._event_steps.setdefault(event, [])
            if len(steps) < 1000:
                steps.append(int(step))

    def report(self) -> dict[str, Any]:
        """The record entry: name, version, severity, resolved parameters and what it did."""
        return {
            "name": self.name,
            "version": self.version,
            "channel": self.channel,
            "severity": self.severity,
            "params": as_dict(self.params),
            "events": dict(self._events),
            "event_steps": {k: list(v) for k, v in self._event_steps.items()},
        }

    def describe(self) -> dict[str, Any]:
        """Configuration only (no events): what the manifest and the pair key see."""
        return {"name": self.name, "version": self.version, "severity": self.severity, "params": as_dict(self.params)}


class InstructionStressor(Stressor):
    channel = "instruction"
    touches = frozenset({"instruction"})

    @abc.abstractmethod
    def instruction(self, text: str, rng: np.random.Generator) -> str:
        """Return the instruction the backbone will receive."""


class ObservationStressor(Stressor):
    channel = "observation"
    # Cameras this stressor needs rendered even if the backbone does not read them (rarely: most stressors only
    # touch what the backbone reads). Empty: touch only what is present.
    cameras: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.legacy_query = not _takes_query(cls.observation)

    @abc.abstractmethod
    def observation(self, obs: Observation, rng: np.random.Generator, query: Query) -> Observation:
        """Return a perturbed copy of `obs` (never modify its arrays in place)."""

    def stress_observation(self, obs: Observation, query: Query, *, counting: bool = True) -> Observation:
        """What the observation layer calls: `observation` with the draw keyed by `query`. `counting=False` when the
        layer replays the reading for another view of the same step (a guard's per-step view): events are not
        counted twice."""
        self._counting = counting
        try:
            rng = self.rng(query.step, query.number)
            if self.legacy_query:
                self.query = query
                return self.observation(obs, rng)  # type: ignore[call-arg]
            return self.observation(obs, rng, query)
        finally:
            self._counting = True


class ActionStressor(Stressor):
    channel = "action"
    touches = frozenset({"action"})

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.legacy_query = not _takes_query(cls.action)

    @abc.abstractmethod
    def action(self, chunk: np.ndarray, rng: np.random.Generator, query: Query) -> np.ndarray:
        """Return the chunk as the action channel delivers it (a new array; `chunk` is read-only). `query` is the
        query that produced it: `chunk[i]` is the action for policy step `query.step + i`."""

    def stress_action(self, chunk: np.ndarray, query: Query) -> np.ndarray:
        """What the action layer calls: `action` with the draw keyed by `query`."""
        rng = self.rng(query.step, query.number)
        if self.legacy_query:
            self.query = query
            return self.action(chunk, rng)  # type: ignore[call-arg]
        return self.action(chunk, rng, query)


class SimStressor(Stressor):
    """Perturbs the simulator once, at episode start.

    The env is reused across episodes (and across stress conditions), so whatever `apply` changes in the MuJoCo
    *model* must not reach the next episode. Write model fields through `set_model(array, index, value)`: the base
    remembers the original value and `restore()` (called by the episode loop when the episode ends, whatever
    happened) writes it back. State in MjData (qpos, qvel) needs no restoring: every episode starts from
    `set_init_state`, which sets the whole state.
    """

    channel = "sim"

    def begin_episode(self, context: EpisodeContext) -> None:
        self._saved: list[tuple[np.ndarray, Any, np.ndarray]] = []
        super().begin_episode(context)

    @abc.abstractmethod
    def apply(self, sim: Any, rng: np.random.Generator) -> None:
        """Perturb the simulator at episode start. `sim` is the suite's `SimHandle` (MuJoCo model and data)."""

    def set_model(self, array: np.ndarray, index: Any, value: Any) -> None:
        """`array[index] = value` on a model array, remembering the original for `restore()`."""
        saved = getattr(self, "_saved", None)
        if saved is None:
            saved = self._saved = []
        saved.append((array, index, np.array(array[index], copy=True)))
        array[index] = value

    @property
    def changed(self) -> bool:
        """Whether `apply` did anything this episode: a `set_model` write or a noted event (note what you do; the
        record needs it anyway). The loop recomputes observations only then, so a sim stressor at severity 0
        leaves the episode bit-identical to no stress at all."""
        return bool(getattr(self, "_saved", None)) or bool(self._events)

    def restore(self, sim: Any) -> None:
        """Undo every `set_model` write of this episode, newest first (override to undo anything else)."""
        for array, index, original in reversed(getattr(self, "_saved", [])):
            array[index] = original
        self._saved = []


def _takes_query(method: Any) -> bool:
    """Whether a channel method (`self, x, rng, query`) takes the query, or has the first form (`self, x, rng`)."""
    params = list(inspect.signature(method).parameters.values())
    if any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in params):
        return True
    positional = [p for p in params if p.kind in (inspect.Parameter.POSITIONAL_ONLY,
                                                   inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 4 or "query" in {p.name for p in params}


CHANNEL_BASES: dict[str, type[Stressor]] = {
    "instruction": InstructionStressor,
    "observation": ObservationStressor,
    "action": ActionStressor,
    "sim": SimStressor,
}
