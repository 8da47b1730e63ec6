"""Plugins for the serving tests (`--plugin tests.serving_plugins`).

- `gpu-cam`: `digest-cam` (actions a function of every frame and the proprio it reads) that declares it would run
  on `gpus` GPUs, so that `run --workers N` takes the GPU-backbone path (one served model for all workers) on a
  machine without one. The declaration is all that differs: the model itself is a hash.
"""

from __future__ import annotations

from dataclasses import dataclass

from harness.interfaces.hookspecs import hookimpl
from harness.interfaces.params import param
from tests.throughput_plugins import DigestCamera, DigestParams


@dataclass(frozen=True)
class GpuCamParams(DigestParams):
    gpus: int = param(1, lo=0, hi=8, help="GPUs it declares it would run on")


class GpuCamera(DigestCamera):
    name = "gpu-cam"
    version = "1.0"
    summary = "test backbone: digest-cam that declares GPUs"
    Params = GpuCamParams

    @classmethod
    def gpu_count(cls, params: GpuCamParams) -> int:
        return params.gpus


@hookimpl
def register_backbones(register) -> None:
    register(GpuCamera)
