"""The policy stack: backbone, stress layers and guard share one small protocol and nest like wrappers.

    ObservationStress< Guard< ActionStress< InstructionStress< Backbone > > > >

(`harness.layers.stack.build_stack` builds it and says why each layer sits where it does.) The episode loop talks
only to the outermost layer: `reset(instruction, context)` once, `act(obs, query)` when its action queue is empty,
`before_execute(action, obs)` and `observe(action, obs)` around each `env.step`. A layer that has nothing to do for
a call passes it inward, so the identity guard is a pure pass-through (an A/A test).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.interfaces.backbone import ACTION_DIM, Backbone, EpisodeContext, Observation


@dataclass(frozen=True)
class Query:
    """Where a backbone query happens: the policy step, and its number at that step (0 = the loop's own query;
    1, 2, ... = extra queries a guard makes at the same step)."""

    step: int
    number: int = 0


class BadChunk(Exception):
    """A backbone returned something that is not a (k, 7) chunk."""


class Layer:
    """Pass-through base; subclasses override what their channel needs."""

    kind = "layer"
    # True for a layer that looks at every executed step (`before_execute`, `observe`): the loop then builds the
    # step's observation for it even between queries. A guard does; stress layers act only at queries.
    watches_steps = False

    def __init__(self, inner: "Layer | None") -> None:
        self.inner = inner

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        assert self.inner is not None
        self.inner.reset(instruction, context)

    def act(self, obs: Observation, query: Query) -> np.ndarray:
        assert self.inner is not None
        return self.inner.act(obs, query)

    def before_execute(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        return self.inner.before_execute(action, obs) if self.inner is not None else action

    def observe(self, action: np.ndarray, obs: Observation) -> None:
        if self.inner is not None:
            self.inner.observe(action, obs)

    def add_report(self, reports: "EpisodeReports") -> None:
        """Put what this layer did this episode into `reports` (the episode loop asks every layer, outermost
        first); default: nothing to report."""

    def layers(self) -> list["Layer"]:
        """This layer and every layer inside it, outermost first."""
        out: list[Layer] = []
        layer: Layer | None = self
        while layer is not None:
            out.append(layer)
            layer = layer.inner
        return out

    def label(self) -> str:
        return type(self).__name__

    def __repr__(self) -> str:
        return f"<{self.label()}{repr(self.inner) if self.inner is not None else ''}>"


class BackboneLayer(Layer):
    """The innermost layer: calls the backbone, checks the chunk's shape, counts queries, keeps proposals.

    A guard's re-query (number >= 1) of a deterministic backbone whose input is the same as the loop's own query
    at that step (the cameras the backbone reads, and the proprio when it reads it) gets the chunk that query
    returned, without calling the backbone: calling it again would return the same chunk at the same cost, and a
    backbone with per-episode memory (a phase machine, an action queue) must not see one observation twice. Such a
    re-query is a *channel re-draw* (only the stressed channels draw again; counted in `redraws`). A backbone that
    declares `stochastic = True` (it samples: diffusion, flow matching, a sampled latent or code) is called again
    on every re-query, a fresh sample; every call, the loop's and the guard's, is counted in `queries`: the
    compute a deployment pays.
    """

    kind = "backbone"

    def __init__(self, backbone: Backbone, keep_proposals: bool = False) -> None:
        super().__init__(None)
        self.backbone = backbone
        self.keep_proposals = keep_proposals
        self.instruction_given: str | None = None
        self.queries = 0
        self.redraws = 0
        self.backbone_seconds = 0.0
        self.proposals: list[tuple[int, int, np.ndarray]] = []
        self._resamples = bool(backbone.stochastic)
        self._spec = None if self._resamples else backbone.spec()
        self._chunk_size = backbone.spec().chunk_size
        self._privileged = backbone.spec().privileged
        self._last: tuple[int, bytes, np.ndarray] | None = None
        # The chunk the backbone itself proposed at the loop's last query (number 0), before any stress or guard
        # layer changed it: what a demonstration labels as the intended actions (`demos --label intended`).
        self.loop_chunk: np.ndarray | None = None

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.instruction_given = instruction
        self.queries = 0
        self.redraws = 0
        self.backbone_seconds = 0.0
        self.proposals = []
        self._last = None
        self.loop_chunk = None
        self.backbone.reset(instruction, context)

    def _input_key(self, obs: Observation) -> bytes:
        h = hashlib.blake2b(digest_size=16)
        spec = self._spec
        for cam in spec.cameras:
            img = obs.images.get(cam)
            h.update(cam.encode() + (np.ascontiguousarray(img).tobytes() if img is not None else b"-"))
        if spec.proprio:
            h.update(np.ascontiguousarray(obs.proprio, dtype=np.float64).tobytes())
        return h.digest()

    def act(self, obs: Observation, query: Query) -> np.ndarray:
        if obs.privileged is not None and not self._privileged:
            obs = obs.replace(privileged=None)  # there for a privileged guard; this backbone declared no such access
        key = b"" if self._resamples else self._input_key(obs)
        last = self._last
        if query.number > 0 and last is not None and last[0] == query.step and last[1] == key:
            chunk = last[2]
            self.redraws += 1
        else:
            started = time.perf_counter()
            raw = self.backbone.act(obs)
            self.backbone_seconds += time.perf_counter() - started
            self.queries += 1
            chunk = as_chunk(raw, self.backbone.name)
            if len(chunk) > self._chunk_size:  # more than it declared: a guard would judge actions it never planned for
                raise BadChunk(f"{self.backbone.name} returned {len(chunk)} actions; it declares chunk_size "
                               f"{self._chunk_size}")
            if query.number == 0 and not self._resamples:
                self._last = (query.step, key, chunk)
        if query.number == 0:
            self.loop_chunk = chunk
        if self.keep_proposals:
            self.proposals.append((query.step, query.number, chunk.copy()))
        return chunk

    def label(self) -> str:
        return f"Backbone {self.backbone.name}"


def as_chunk(raw: Any, source: str) -> np.ndarray:
    """Coerce a backbone's output to a float64 (k, 7) array or raise `BadChunk` saying what was wrong."""
    try:
        chunk = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise BadChunk(f"{source} returned something that is not numeric: {exc}") from None
    if chunk.ndim == 1 and chunk.shape[0] == ACTION_DIM:
        chunk = chunk[None, :]
    if chunk.ndim != 2 or chunk.shape[1] != ACTION_DIM or chunk.shape[0] < 1:
        raise BadChunk(f"{source} returned shape {tuple(chunk.shape)}; expected (k, {ACTION_DIM}) with k >= 1")
    chunk.setflags(write=False)
    return chunk


class ReportingLayer(Layer):
    """A layer whose state goes into the episode record (stress layers, guards)."""

    def report(self) -> Any:
        return None


@dataclass
class EpisodeReports:
    """What the layers of one episode report for its record: stressor entries, and the guard's report."""

    stress: list[dict[str, Any]] = field(default_factory=list)
    guard: dict[str, Any] | None = None
