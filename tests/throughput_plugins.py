"""Plugins for the throughput tests (`--plugin tests.throughput_plugins`).

- `digest-cam`: a camera backbone (chunk 8 by default) whose actions are a function of the frames it receives, so
  an episode's `actions_digest` certifies every frame; it also keeps the digest of every frame it saw, in memory
  and, when `RCRM_TEST_DIGESTS` names a file, appended to it (for runs in worker processes).
- `digest-probe`: an observation stressor that declares the wrist camera (which the backbone does not read), so
  on-demand rendering must render it for the stressor; it records what it received and brightens the wrist image.
- `model-poke`: a sim stressor that edits the model *directly* (not through `set_model`), so nothing but the env's
  own reset can undo it: the test that the cheap reset lets no edit leak into the next episode.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import numpy as np

from harness.interfaces.backbone import Backbone, BackboneSpec, EpisodeContext, Observation
from harness.interfaces.hookspecs import hookimpl
from harness.interfaces.params import param
from harness.interfaces.policy import Query
from harness.interfaces.stressor import ObservationStressor, SimStressor

DIGESTS_ENV = "RCRM_TEST_DIGESTS"
RECEIVED: list[tuple[str, int, str, str]] = []  # (who, step, camera, digest)


def digest(img: np.ndarray) -> str:
    return hashlib.blake2b(np.ascontiguousarray(img).tobytes(), digest_size=8).hexdigest()


def _log(who: str, step: int, cam: str, value: str, context: EpisodeContext | None) -> None:
    RECEIVED.append((who, step, cam, value))
    path = os.environ.get(DIGESTS_ENV)
    if path and context is not None:
        with open(path, "a") as f:
            f.write(f"{context.task_id} {context.init_index} {context.arm} {who} {step} {cam} {value}\n")


@dataclass(frozen=True)
class DigestParams:
    chunk_size: int = param(8, lo=1, hi=64, help="actions per query")
    both: bool = param(False, help="read both cameras (default: agentview only)")


class DigestCamera(Backbone):
    name = "digest-cam"
    version = "1.0"
    summary = "test backbone: actions are a function of the frames it reads"
    Params = DigestParams

    def spec(self) -> BackboneSpec:
        cams = ("agentview", "robot0_eye_in_hand") if self.params.both else ("agentview",)
        return BackboneSpec(chunk_size=self.params.chunk_size, cameras=cams, proprio=True)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.context = context

    def act(self, obs: Observation) -> np.ndarray:
        h = hashlib.blake2b(digest_size=32)
        for cam in sorted(obs.images):
            _log("backbone", obs.step, cam, digest(obs.images[cam]), getattr(self, "context", None))
            h.update(obs.images[cam].tobytes())
        h.update(np.asarray(obs.proprio, dtype=np.float64).tobytes())
        raw = np.frombuffer(h.digest(), dtype=np.uint8)[:7].astype(np.float64)
        step = (raw / 255.0 - 0.5) * 0.6  # small moves in [-0.3, 0.3]
        step[6] = 1.0 if raw[6] > 127 else -1.0
        return np.tile(step, (self.params.chunk_size, 1))


@dataclass(frozen=True)
class ProbeParams:
    add: int = param(3, lo=0, hi=50, help="added to every wrist pixel (mod 256)")


class DigestProbe(ObservationStressor):
    name = "digest-probe"
    version = "1.0"
    summary = "test stressor: reads the wrist camera and brightens it"
    Params = ProbeParams
    cameras = ("robot0_eye_in_hand",)
    severities = {0: {"add": 0}, 1: {"add": 1}, 2: {"add": 2}, 3: {"add": 3}, 4: {"add": 4}, 5: {"add": 5}}

    def observation(self, obs: Observation, rng: np.random.Generator, query: Query) -> Observation:
        images = dict(obs.images)
        for cam, img in obs.images.items():
            _log("stressor", obs.step, cam, digest(img), self.context)
        wrist = images.get("robot0_eye_in_hand")
        if wrist is not None:
            images["robot0_eye_in_hand"] = (wrist.astype(np.uint16) + self.params.add).astype(np.uint8)
        return obs.replace(images=images)


@dataclass(frozen=True)
class PokeParams:
    scale: float = param(1.0, lo=0.0, hi=1.0, help="how far the edits go")


class ModelPoke(SimStressor):
    name = "model-poke"
    version = "1.0"
    summary = "test stressor: edits camera, light, friction, gravity and a fixture directly in the model"
    Params = PokeParams
    severities = {0: {"scale": 0.0}, 1: {"scale": 0.2}, 2: {"scale": 0.4}, 3: {"scale": 0.6}, 4: {"scale": 0.8},
                  5: {"scale": 1.0}}

    def apply(self, sim, rng: np.random.Generator) -> None:
        m = sim.model
        s = self.params.scale
        m.cam_pos[:] += 0.05 * s
        m.light_diffuse[:] *= 1.0 - 0.5 * s
        m.geom_friction[:, 0] *= 1.0 + s
        m.body_pos[-1] += 0.02 * s
        m.opt.gravity[2] *= 1.0 + 0.1 * s
        m.vis.headlight.ambient[:] = 0.5 * s
        self.note("poked")


@hookimpl
def register_backbones(register) -> None:
    register(DigestCamera)


@hookimpl
def register_stressors(register) -> None:
    register(DigestProbe)
    register(ModelPoke)
