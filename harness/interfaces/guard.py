"""The guard interface (the layer that puts a guard on the policy stack is `harness/layers/guard.py`).

A guard sees the chunk as the action channel delivered it, the observation, and the episode's history; it is never
told which stressor runs (its inputs are the same objects whatever the stress). It returns the chunk to execute,
may ask for extra chunks through `requery` (each a fresh draw of the stressed channel), and may replace a single
action just before it is executed.

    class Identity(Guard):
        name = "identity"
        version = "1.0"
        summary = "passes every action through"

        def review(self, chunk, obs, requery):
            return chunk
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.interfaces.params import NoParams

Requery = Callable[[], np.ndarray]


class Guard(abc.ABC):
    """Base class of guard plugins."""

    name: ClassVar[str]
    version: ClassVar[str]
    summary: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams
    # True when the guard reads simulator state a real robot lacks (a snapshot used as a model); records say so.
    privileged: ClassVar[bool] = False
    # When only some parameters make it privileged (`declares_privileged`), which, in words ("selector=expert"):
    # `rcrm-harness list` shows it, so a reader knows before running.
    privileged_when: ClassVar[str] = ""
    # Cameras the guard reads at queries besides the backbone's (a verifier that looks at both); the worker renders
    # them for the guarded arm. An instance may set it in `load()` when it depends on the parameters.
    cameras: tuple[str, ...] = ()
    # True when `load` reads the `--calibration` file; `run` refuses `--calibration` for a guard that does not.
    uses_calibration: ClassVar[bool] = False
    # True for the guard that `--guard on` and `calibrate` choose when no guard is named (RCRM-Guard declares it); at
    # most one registered guard may, so the core never names one.
    default: ClassVar[bool] = False

    # The `--guard-opt` assignments that make this guard score every chunk and change nothing, for `rcrm-harness
    # calibrate` (e.g. RCRM-Guard's variant=record); None: the guard has nothing to calibrate.
    recording_opts: ClassVar[tuple[tuple[str, str], ...] | None] = None

    def __init__(self, params: Any) -> None:
        self.params = params

    # -- before the run: the parent process asks these of the class --------------------------------------------------
    @classmethod
    def check_params(cls, params: Any, calibration: str | None) -> None:
        """Checked before anything is written (models load, the calibration file is valid); raise `UsageError`
        naming the fix. Default: nothing beyond what `Params` itself checks."""

    @classmethod
    def default_calibration(cls, guard_opts: dict[str, str], backbone: str, backbone_opts: tuple,
                            suite: str) -> str | None:
        """The calibration file a run uses when `--calibration` is not given (one shipped for this backbone and
        suite, say); None: none. Only asked of a guard that `uses_calibration`."""
        return None

    @classmethod
    def calibration_note(cls, calibration: str | None) -> str | None:
        """The start-up line naming the calibration in use (None: no line)."""
        if not cls.uses_calibration:
            return None
        return f"{cls.name} calibration: {calibration or 'none'}"

    @classmethod
    def calibration_document(cls, guarded: list[Any], meta: dict[str, Any]) -> dict[str, Any]:
        """`rcrm-harness calibrate`: the calibration file (a JSON document with an `episodes` list and a `stats`
        dict of `episodes`, `successes`, `chunks`) from the guarded records of a clean run with `recording_opts`."""
        raise NotImplementedError(f"guard {cls.name} writes no calibration file")

    @classmethod
    def declares_privileged(cls, params: Any) -> bool:
        """Whether this guard with these parameters reads the simulator (a privileged selector, say); the manifest,
        the records and `run --require-unprivileged` ask this. An instance whose access depends on its parameters
        sets `self.privileged` to the same answer. Default: the class's `privileged`."""
        return bool(cls.privileged)

    @classmethod
    def record_label(cls, params: Any) -> str:
        """The records' `guard` field for this guard with these parameters (a variant belongs in it)."""
        return cls.name

    @classmethod
    def calibration_episodes(cls, calibration_path: str) -> set[str]:
        """The scenes the calibration file was fitted on (`harness.infra.init_source.init_key` strings), so a run that
        evaluates on them can say so; empty when the guard cannot tell."""
        return set()

    @classmethod
    def audit(cls, report: dict[str, Any], params: Any) -> list[str] | None:
        """Problems with one episode's decisions against the guard's own stated rules (`rcrm-harness audit`);
        [] when every decision holds, None when this guard keeps no decision records it could be audited on."""
        return None

    @classmethod
    def auditor(cls, params: Any, calibration: str | None) -> Callable[[Any], list[str] | None]:
        """The check `rcrm-harness audit` applies to each guarded record (an `EpisodeRecord`) of a run: its
        problems, [] when every decision holds, None when the guard keeps nothing it could be audited on. Made once
        per run (it may load the calibration and models; raise `UsageError` when it cannot). Default: `audit` on
        the record's guard report."""
        return lambda record: cls.audit(record.guard_report or {}, params)

    @classmethod
    def input_files(cls, params: Any, calibration: str | None) -> dict[str, dict[str, Any]]:
        """The files this guard reads (models, calibration) by name, each with at least its `sha256`: the run's
        manifest carries them, so a result names the exact files it depends on. Default: none."""
        return {}

    def load(self, calibration_path: str | None) -> None:
        """Once per worker; `calibration_path` is the file from `rcrm-harness calibrate`, or None."""

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        """Start an episode (the instruction as given to the backbone)."""

    def attach_backbone(self, backbone: Any) -> None:
        """Only a guard that declares privileged access is shown the backbone itself (before each `reset`), to ask
        it what the policy would do from states it simulates (the `TaskEnv` comes with the privileged view).
        Its calls are the guard's to count: they are not the loop's queries. Default: ignored."""

    @abc.abstractmethod
    def review(self, chunk: np.ndarray, obs: Observation, requery: Requery) -> np.ndarray:
        """Return the chunk to execute. `requery()` returns a further chunk for the same observation."""

    def before_execute(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        """Last look at one action before `env.step`; `obs` has no images on steps nobody renders."""
        return action

    def observe(self, action: np.ndarray, obs: Observation) -> None:
        """The action that was executed and the observation it led to."""

    def report(self) -> dict[str, Any]:
        """Episode summary for the record: interventions, extra queries, added latency, decision records."""
        return {}

    def describe(self) -> dict[str, Any]:
        return {}
