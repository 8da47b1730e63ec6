"""What the episode loop needs from a task environment. Suites implement it (see `suites/libero_env.py`)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from harness.interfaces.backbone import Observation
from harness.infra.init_source import FreshPlacement


class TaskEnv(Protocol):
    """One simulator for one task, reused across that task's episodes and arms.

    `frames` on `step` names the cameras whose frames the observation returned by *this* step must carry (the next
    query will read them); an empty tuple means nobody looks at this step's frames.
    """

    constructions: int

    def prepare(self, cameras: tuple[str, ...], every_step: bool) -> None: ...

    def reset(self, init_state: "np.ndarray | FreshPlacement", init_index: int | None = None) -> None:
        """Reset to `init_state`; a `FreshPlacement` is sampled by the env's own reset (suites that support it)."""

    def step(self, action: np.ndarray, frames: tuple[str, ...]) -> bool: ...

    def observation(self, step: int, cameras: tuple[str, ...], privileged: bool) -> Observation: ...

    def sim_handle(self) -> Any: ...

    def refresh(self, frames: tuple[str, ...]) -> None: ...

    def state(self) -> np.ndarray: ...

    def snapshot(self) -> Any:
        """Everything the next steps depend on, for `restore` (a privileged guard simulates forward and comes back).
        A suite that cannot take one raises NotImplementedError; nothing in the official loop asks for it."""

    def restore(self, snapshot: Any) -> None:
        """Back to `snapshot()`'s state exactly: the steps that follow are those that would have followed it."""

    def frame(self, camera: str) -> np.ndarray | None: ...

    def close(self) -> None: ...
