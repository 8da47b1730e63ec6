"""The suite interface: a named list of tasks, their init states, their episode budget, and an env factory."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from harness.interfaces.env import TaskEnv


@dataclass(frozen=True)
class TaskInfo:
    task_id: int
    name: str
    instruction: str


class Suite(abc.ABC):
    """Base class of suite plugins. One instance per process; `make_env` is called once per (worker, task)."""

    name: ClassVar[str]
    version: ClassVar[str]
    summary: ClassVar[str] = ""
    aliases: ClassVar[tuple[str, ...]] = ()
    max_steps: ClassVar[int]
    max_steps_source: ClassVar[str] = ""
    init_states_per_task: ClassVar[int] = 50
    # Whether its envs can sample a fresh placement (`harness.infra.init_source.FreshPlacement`) for `--init fresh:N`.
    fresh_placements: ClassVar[bool] = False

    @abc.abstractmethod
    def task_count(self) -> int: ...

    @abc.abstractmethod
    def task(self, task_id: int) -> TaskInfo: ...

    @abc.abstractmethod
    def init_states(self, task_id: int) -> np.ndarray: ...

    @abc.abstractmethod
    def make_env(self, task_id: int) -> TaskEnv: ...

    def describe(self) -> dict[str, Any]:
        """Protocol facts for the manifest."""
        return {
            "suite": self.name,
            "max_steps": self.max_steps,
            "max_steps_source": self.max_steps_source,
            "init_states_per_task": self.init_states_per_task,
            "tasks": self.task_count(),
        }
