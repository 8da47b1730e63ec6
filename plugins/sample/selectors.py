"""Selectors of the sample-and-verify guard: which of K candidate chunks to execute.

The interface (fixed; a learned verifier implements the same):

    @dataclass(frozen=True)
    class QueryContext:          # what a deployed guard has at a query
        images: dict[str, np.ndarray]   # camera name -> HxWx3 uint8 (both cameras, rotated as backbones get them)
        proprio: np.ndarray              # the 8-D robot state vector the backbone sees
        instruction: str
        step: int

    class Selector(Protocol):
        name: str
        privileged: bool        # True: reads the simulator (the expert); the guard and its records then say so
        needs_images: bool      # True: the guard must have both cameras rendered at each query
        def choose(self, ctx: QueryContext, candidates: np.ndarray, rng: np.random.Generator, obs) -> int: ...

`candidates` is K x T x 7 (candidate 0 is the chunk the policy stack delivered); `rng` is keyed by (run seed,
suite, task, scene, step), so a selector's random choice is the same in every run of the same command; `obs` is the
guard's `Observation` (its `privileged` view is None unless the selector is privileged). `choose` returns an index
in [0, K).

A selector may also hold `last_scores` (K,), its scores of the query's candidates, and `last_detail`, a dict of
what else it found at the query; the guard's decision record then shows them, so a reader sees why a candidate
was chosen. A selector with `bind(backbone, context)` is given the backbone at each episode's start (privileged
selectors only: the guard is shown it because it declares privileged access), and one with `report()` adds its
episode summary to the guard's.

Selectors are made by name from `SELECTORS`: name -> `SelectorEntry(make, privileged, expert, check, files)`.
`make(options)` builds one per worker; `check(options)`, when given, runs in the parent before anything is written
and raises `UsageError` naming the fix; `files(options)`, when given, names the files the selector reads with their
sha256 (the run's manifest lists them under `guard.files`). The learned verifier (`selector=verifier`) lives in
`harness.plugins.sample.verifier`, which provides `make_selector(options) -> Selector`, `check_options(options) ->
None` and `input_files(options)`; it is imported only when that selector is asked for, so this module does not
depend on it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from harness.errors import UsageError


@dataclass(frozen=True)
class QueryContext:
    """What a deployed guard has at a query: both camera images, the proprio, the instruction, the step."""

    images: dict[str, np.ndarray]
    proprio: np.ndarray
    instruction: str
    step: int


class Selector(Protocol):
    name: str
    privileged: bool
    needs_images: bool

    def choose(self, ctx: QueryContext, candidates: np.ndarray, rng: np.random.Generator, obs: Any) -> int: ...


@dataclass(frozen=True)
class SelectorOptions:
    """What a selector is built from: `path` (`--guard-opt path=...`, a model file for selectors that read one),
    the guard's expert labeller for selectors that ask the expert (None otherwise), and `budget` (`rollouts`: the
    most simulations per episode of a selector that simulates)."""

    path: str = ""
    expert: Any = None
    budget: int = 0


@dataclass(frozen=True)
class SelectorEntry:
    make: Callable[[SelectorOptions], Selector]
    privileged: bool
    expert: bool = False  # asks the scripted expert (the guard then keeps one, planning at every step)
    check: Callable[[SelectorOptions], None] | None = None
    files: Callable[[SelectorOptions], dict[str, dict[str, Any]]] | None = None


class FirstSelector:
    """Candidate 0, the chunk the stack delivered: with it the guard executes what the unguarded arm executes (the
    identity verifier of the A/A check)."""

    name = "first"
    privileged = False
    needs_images = False

    def choose(self, ctx: QueryContext, candidates: np.ndarray, rng: np.random.Generator, obs: Any) -> int:
        return 0


class RandomSelector:
    """One of the same K candidates, drawn from the keyed generator: the equal-budget control of a verifier (is it
    the verifier or the sampling?)."""

    name = "random"
    privileged = False
    needs_images = False

    def choose(self, ctx: QueryContext, candidates: np.ndarray, rng: np.random.Generator, obs: Any) -> int:
        return int(rng.integers(0, len(candidates)))


class LastSelector:
    """The last candidate. With `proposal=mix`, `sigma=0` and `k = samples + 1` it is the vote of the policy chunks
    (their mean, gripper by majority): the fixed rule a learned verifier over the same candidates has to beat."""

    name = "last"
    privileged = False
    needs_images = False

    def choose(self, ctx: QueryContext, candidates: np.ndarray, rng: np.random.Generator, obs: Any) -> int:
        return len(candidates) - 1


class ExpertSelector:
    """The privileged ceiling: the candidate closest (`chunk_distance`) to the chunk the scripted expert plans from
    this state. Where the expert cannot plan, candidate 0 (the guard's report says so at that query)."""

    name = "expert"
    privileged = True
    needs_images = False

    def __init__(self, expert: Any) -> None:
        if expert is None:
            raise ValueError("the expert selector needs the guard's expert labeller")
        self.expert = expert

    def choose(self, ctx: QueryContext, candidates: np.ndarray, rng: np.random.Generator, obs: Any) -> int:
        label = self.expert.label(obs, candidates.shape[1])
        if label is None:
            return 0
        return int(np.argmin(chunk_distances(candidates, label)))


def chunk_distances(candidates: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Each candidate's distance to `reference` (T x 7): the mean over the chunk's steps of the 7-D L2 distance of
    the actions (gripper included: a wrong gripper command costs 2 at that step)."""
    diff = np.asarray(candidates, dtype=np.float64) - np.asarray(reference, dtype=np.float64)[None]
    return np.linalg.norm(diff, axis=2).mean(axis=1)


VERIFIER_MODULE = "harness.plugins.sample.verifier"


def _verifier_make(options: SelectorOptions) -> Selector:
    return _verifier().make_selector(options)


def _verifier_check(options: SelectorOptions) -> None:
    _verifier().check_options(options)


def _verifier_files(options: SelectorOptions) -> dict[str, dict[str, Any]]:
    return _verifier().input_files(options)


def _rollout_make(options: SelectorOptions) -> Selector:
    from harness.plugins.sample.rollout import RolloutSelector

    return RolloutSelector(options.budget)


def _verifier() -> Any:
    try:
        return importlib.import_module(VERIFIER_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name != VERIFIER_MODULE:
            raise
        raise UsageError("selector verifier: the learned verifier is not installed in this checkout "
                         f"({VERIFIER_MODULE}); choose selector=first, random or expert") from None


SELECTORS: dict[str, SelectorEntry] = {
    "first": SelectorEntry(lambda options: FirstSelector(), privileged=False),
    "random": SelectorEntry(lambda options: RandomSelector(), privileged=False),
    "last": SelectorEntry(lambda options: LastSelector(), privileged=False),
    "expert": SelectorEntry(lambda options: ExpertSelector(options.expert), privileged=True, expert=True),
    "rollout": SelectorEntry(_rollout_make, privileged=True),
    "verifier": SelectorEntry(_verifier_make, privileged=False, check=_verifier_check, files=_verifier_files),
}
