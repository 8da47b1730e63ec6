"""Backbones that fail on purpose, loaded with `--plugin tests.faulty_plugins` by the robustness tests."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.interfaces.backbone import DUMMY_ACTION, Backbone, BackboneSpec, EpisodeContext, Observation
from harness.interfaces.hookspecs import hookimpl
from harness.interfaces.params import param


@dataclass(frozen=True)
class FaultParams:
    at_query: int = param(3, lo=0, hi=10_000, help="the query at which the fault happens")
    init: int = param(-1, lo=-1, hi=49, help="only in this init state (-1: every episode)")
    marker_dir: str = param("", help="crash-once: a folder where the first crash leaves a marker")
    slow_s: float = param(0.0, lo=0.0, hi=60.0, help="sleep this long at every query (for kill tests)")
    privileged: bool = param(False, help="declare the backbone privileged (what crash records must repeat)")


class _Faulty(Backbone):
    version = "1.0"
    Params = FaultParams

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=4, cameras=(), privileged=self.params.privileged, proprio=False)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.queries = 0
        self.context = context

    def act(self, obs: Observation) -> np.ndarray:
        if self.params.slow_s:
            time.sleep(self.params.slow_s)
        q = self.queries
        self.queries += 1
        armed = self.params.init in (-1, self.context.init_index)
        if armed and q == self.params.at_query:
            return self.fault()
        return np.tile(DUMMY_ACTION, (4, 1))

    def fault(self) -> np.ndarray:
        raise NotImplementedError


class Raises(_Faulty):
    name = "test-raises"
    summary = "raises RuntimeError at a given query"

    def fault(self) -> np.ndarray:
        raise RuntimeError("backbone exploded on purpose")


class ReturnsNaN(_Faulty):
    name = "test-nan"
    summary = "returns NaN actions at a given query"

    def fault(self) -> np.ndarray:
        chunk = np.tile(DUMMY_ACTION, (4, 1))
        chunk[1, 2] = np.nan
        return chunk


class OutOfBounds(_Faulty):
    name = "test-oob"
    summary = "returns an action outside [-1, 1] at a given query"

    def fault(self) -> np.ndarray:
        chunk = np.tile(DUMMY_ACTION, (4, 1))
        chunk[0, 0] = 1.5
        return chunk


class BadShape(_Faulty):
    name = "test-shape"
    summary = "returns a (4, 6) chunk at a given query"

    def fault(self) -> np.ndarray:
        return np.zeros((4, 6))


class Hangs(_Faulty):
    name = "test-hang"
    summary = "sleeps for an hour at a given query"

    def fault(self) -> np.ndarray:
        time.sleep(3600)
        raise AssertionError("unreachable")


class CrashOnce(_Faulty):
    name = "test-crash-once"
    summary = "kills its own worker process with SIGKILL, once per marker folder"

    def fault(self) -> np.ndarray:
        marker = Path(self.params.marker_dir) / f"crashed-t{self.context.task_id}-i{self.context.init_index}-{self.context.arm}"
        if not marker.exists():
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return np.tile(DUMMY_ACTION, (4, 1))


class CrashAlways(_Faulty):
    name = "test-crash-always"
    summary = "kills its own worker process with SIGKILL every time"

    def fault(self) -> np.ndarray:
        os.kill(os.getpid(), signal.SIGKILL)
        raise AssertionError("unreachable")


@hookimpl
def register_backbones(register) -> None:
    for cls in (Raises, ReturnsNaN, OutOfBounds, BadShape, Hangs, CrashOnce, CrashAlways):
        register(cls)
