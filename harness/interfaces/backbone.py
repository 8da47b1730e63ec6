"""The backbone interface: what a policy plugin implements, and what it receives.

A backbone is a class registered through the `register_backbones` hook (see `harness.interfaces.hookspecs`). The harness makes
one instance per worker process, calls `load()` once, then for every episode `reset(instruction, context)` and, each
time its action queue is empty, `act(observation)`, which returns a chunk of k x 7 actions executed open loop.

    class Zero(Backbone):
        name = "zero"
        version = "1.0"
        summary = "the dummy action forever; must fail"

        def spec(self) -> BackboneSpec:
            return BackboneSpec(chunk_size=1, cameras=(), privileged=False)

        @classmethod
        def reads(cls, params) -> frozenset[str]:
            return frozenset()  # it reads nothing, so no observation or instruction stressor reaches it

        def act(self, obs: Observation) -> np.ndarray:
            return np.array([[0, 0, 0, 0, 0, 0, -1.0]])

Conventions every backbone receives (checked once, before the first episode):
- actions are 7-D `[dx, dy, dz, drx, dry, drz, gripper]` in [-1, 1] (OSC_POSE deltas), gripper -1 open, +1 closed;
- images are `uint8` HxWx3 at the env's 256x256, **rotated 180 degrees** from robosuite's raw frames
  (`[::-1, ::-1]`), as every published LIBERO checkpoint was trained;
- `proprio` is 8-D: end-effector position (3), axis-angle of the end-effector quaternion (3), gripper qpos (2).
"""

from __future__ import annotations

import abc
import copy
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from harness.interfaces.params import NoParams, param

ACTION_DIM = 7
DUMMY_ACTION = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
CAMERAS = ("agentview", "robot0_eye_in_hand")
# The one option name for how many actions a query returns (`--backbone-opt chunk_size=K`), whatever the backbone.
CHUNK_SIZE = "chunk_size"


def chunk_size_param(default: int, *, lo: int = 1, hi: int = 64, help: str = "actions per query, executed open loop",
                     aliases: tuple[str, ...] = ()) -> Any:
    """The `Params` field of a backbone whose chunk is configurable; name the field `chunk_size` (`CHUNK_SIZE`), so
    that the same option means the same thing for every backbone. `spec().chunk_size` is then what the backbone
    declares, and the harness refuses (an error record, `BadChunk`) any chunk longer than that. `aliases`: the
    option's earlier name in this backbone, still accepted."""
    return param(default, lo=lo, hi=hi, help=help, aliases=aliases)



@dataclass(frozen=True)
class BackboneSpec:
    """What a backbone declares about itself; the harness checks it before episode one.

    chunk_size: actions per query, executed open loop (OFT: 8); a longer chunk from `act` is refused (`BadChunk`).
        A backbone whose chunk is configurable takes it as the option `chunk_size` (`chunk_size_param`).
    cameras: which cameras it reads (subset of `CAMERAS`); only these are rendered for it.
    privileged: reads simulator state a real robot would not have (object poses, the BDDL goal).
    proprio: whether it reads the 8-D proprio vector.
    """

    chunk_size: int
    cameras: tuple[str, ...] = ()
    privileged: bool = False
    proprio: bool = True

    def __post_init__(self) -> None:
        if self.chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {self.chunk_size}")
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"unknown cameras {unknown}; LIBERO renders {list(CAMERAS)}")


@dataclass(frozen=True)
class EpisodeContext:
    """Which episode this is. Stressors key their randomness on it; backbones may ignore it."""

    suite: str
    task_id: int
    task_name: str
    init_index: int
    seed: int
    arm: str
    max_steps: int
    # The init part of the pair key for a fresh placement ("f3@100"); empty for an official init state.
    init_token: str = ""

    @property
    def scene(self) -> int | str:
        """What per-episode random draws are keyed on: the index of an official init state, or the fresh placement's
        token. Keyed on the bare index, fresh placement 0 would share official init state 0's stress realisation
        (and a ReST loop would train on the very corruptions it is evaluated on)."""
        return self.init_token or self.init_index


@dataclass
class Observation:
    """One observation as a backbone (or guard) sees it.

    images: camera -> uint8 HxWx3, rotated 180 degrees; holds only the cameras requested, and is empty on steps
        where nobody looks (the harness renders on demand).
    proprio: 8-D float64, see the module docstring.
    robot: robosuite's robot-state entries (`robot0_eef_pos`, `robot0_eef_quat` (xyzw), `robot0_gripper_qpos`,
        `robot0_joint_pos`, ...): what a real robot also knows.
    step: policy step (0 = the first step after the wait steps).
    privileged: only for backbones that declare `privileged=True`: a `PrivilegedView` on the simulator.
    """

    images: dict[str, np.ndarray]
    proprio: np.ndarray
    robot: Mapping[str, np.ndarray]
    step: int
    privileged: Any = None

    def replace(self, **changes: Any) -> "Observation":
        return dataclasses.replace(self, **changes)


class Backbone(abc.ABC):
    """Base class of every backbone plugin. Subclasses set `name`, `version`, `summary`, optionally `Params`."""

    name: ClassVar[str]
    version: ClassVar[str]
    summary: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams
    # The extra to install (`pip install rcrm-harness[<extra>]`) when its imports are missing; None = always present.
    extra: ClassVar[str | None] = None
    # True when `act` draws a random sample (diffusion, flow matching, a sampled latent or code): a guard's re-query
    # then calls the backbone again for a fresh sample. False: `act` is a function of its input, so a re-query with
    # the loop's input is answered with the loop's chunk (no compute). An instance may set it in `load()` when it
    # depends on the checkpoint.
    stochastic: bool = False
    # How many queries (of different clients of `rcrm-harness serve`) `act_batch` answers in one forward pass. 1 = no
    # batching; a backbone may raise it on its instance in `load()` when it depends on what was loaded.
    max_batch: int = 1

    def __init__(self, params: Any) -> None:
        self.params = params

    @classmethod
    def available(cls) -> str | None:
        """None when the backbone can load here, else one line saying what to install."""
        return None

    @classmethod
    def check_params(cls, params: Any) -> None:
        """Checked in the parent before anything is written (a checkpoint exists, options agree); raise `UsageError`
        naming the fix. Default: nothing beyond what `Params` itself checks."""

    @classmethod
    def suite_facts(cls, params: Any, suite: str) -> dict[str, Any]:
        """What this backbone fixes for a suite before episode one (OpenVLA-OFT: the statistics key it
        un-normalises with); checked in the parent, written into the manifest's protocol and every record. Raise
        `UsageError` when the backbone cannot run that suite as configured."""
        return {}

    def load(self) -> None:
        """Heavy initialisation (weights, devices); called once per worker, before any episode."""

    @abc.abstractmethod
    def spec(self) -> BackboneSpec:
        """Declared conventions; may depend on `self.params` (a configurable chunk size, say)."""

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        """Start an episode. `instruction` is exactly what this backbone is to follow (after any stress)."""

    @abc.abstractmethod
    def act(self, obs: Observation) -> np.ndarray:
        """Return a chunk of shape (k, 7); k may be shorter than `spec().chunk_size` but not zero."""

    def describe(self) -> dict[str, Any]:
        """Facts for the manifest and records: checkpoint path and digest, device, dtype, library versions."""
        return {}

    # -- simulating forward (a privileged guard asks the policy what it would do from states it simulates) -----------
    def snapshot(self) -> Any:
        """What `act` depends on besides its observation and the episode (a sampler's counters, planned actions
        not yet returned), for `restore`. Default None: `act` reads nothing else. A backbone with such memory that
        does not override this makes simulations ahead inexact; the guards that simulate check their predictions
        against what then happened, and say so in their records."""
        return None

    def restore(self, snapshot: Any) -> None:
        """Back to the state `snapshot()` returned."""

    @classmethod
    def reads(cls, params: Any) -> frozenset[str] | None:
        """The inputs this backbone reads with these parameters, known before it loads (`harness.interfaces.reach.INPUTS`:
        `camera:<name>`, `proprio`, `instruction`, `sim` for privileged state). `run` says before episode one when
        a stressor changes nothing it reads, and `list` shows it. None (the default): undeclared, so reachability
        is "unknown" rather than guessed."""
        return None

    def episode_report(self) -> dict[str, Any] | None:
        """Facts about the episode that just ended, for its record's `backbone_report` (None: nothing to say).
        Keys ending in `_s`/`_ms` are timings, which record comparisons ignore."""
        return None

    @classmethod
    def gpu_count(cls, params: Any) -> int:
        """How many GPUs this backbone would run on here with these options (0: the CPU). `run --workers N` then
        shares one served model per GPU among its workers instead of loading a copy in each."""
        return 0

    # -- serving several clients from one loaded model (`rcrm-harness serve`) ---------------------------------------
    def session(self) -> "Backbone":
        """Another client's view of this loaded backbone: it shares the weights and keeps its own episode state.

        The default is a shallow copy, right for a backbone whose `reset` rebinds (never mutates in place) whatever
        it keeps per episode; a backbone holding per-episode state inside a shared object overrides it."""
        return copy.copy(self)

    def act_batch(self, sessions: Sequence["Backbone"], observations: Sequence[Observation]) -> list[np.ndarray]:
        """One chunk per (session, observation), each what `session.act(observation)` returns alone. Called on the
        loaded backbone with at most `max_batch` sessions made by its `session()`; override it to run one forward
        pass."""
        return [s.act(o) for s, o in zip(sessions, observations)]


@dataclass
class PrivilegedView:
    """Simulator access for privileged backbones: the raw robosuite observation and the task's BDDL problem."""

    raw_obs: Mapping[str, np.ndarray]
    goal_state: list[list[str]]
    env: Any = field(repr=False, default=None)
    # The task env itself (`TaskEnv`), for guards that simulate forward from a snapshot (`snapshot`/`restore`).
    task: Any = field(repr=False, default=None)
