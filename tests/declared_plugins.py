"""Third-party extensions for the tests of what plugins declare (`--plugin tests.declared_plugins`): a backbone that
reads only the wrist camera, one that declares nothing, one that returns longer chunks than it declares, and an
observation stressor that declares nothing."""

from __future__ import annotations

import numpy as np

from harness.interfaces.backbone import DUMMY_ACTION, Backbone, BackboneSpec, Observation
from harness.interfaces.hookspecs import hookimpl
from harness.interfaces.policy import Query
from harness.interfaces.stressor import ObservationStressor, severity_table


class WristOnly(Backbone):
    """Reads the wrist camera (and declares it); acts like `zero`."""

    name = "wrist-only"
    version = "1.0"
    summary = "reads the wrist camera, does nothing with it"

    @classmethod
    def reads(cls, params) -> frozenset[str]:
        return frozenset({"camera:robot0_eye_in_hand"})

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=1, cameras=("robot0_eye_in_hand",), proprio=False)

    def act(self, obs: Observation) -> np.ndarray:
        return DUMMY_ACTION[None, :].copy()


class Undeclared(WristOnly):
    """Declares nothing about what it reads (the interface's default)."""

    name = "undeclared"
    reads = Backbone.reads


class Overlong(WristOnly):
    """Declares 2 actions per query and returns 4."""

    name = "overlong"

    def spec(self) -> BackboneSpec:
        return BackboneSpec(chunk_size=2, proprio=False)

    def act(self, obs: Observation) -> np.ndarray:
        return np.repeat(DUMMY_ACTION[None, :], 4, axis=0)


class Shade(ObservationStressor):
    """An observation stressor that declares nothing; darkens whatever images it gets."""

    name = "shade"
    version = "1.0"
    summary = "darkens every image it is given"
    severities = severity_table()

    def observation(self, obs: Observation, rng: np.random.Generator, query: Query) -> Observation:
        return obs.replace(images={k: v // 2 for k, v in obs.images.items()})


@hookimpl
def register_backbones(register) -> None:
    register(WristOnly)
    register(Undeclared)
    register(Overlong)


@hookimpl
def register_stressors(register) -> None:
    register(Shade)
