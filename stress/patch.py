"""`visual-patch`: a deterministic distractor patch pasted on a chosen camera (the seed paper's visual probe)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from harness.interfaces.params import param
from harness.infra.rng import keyed_generator
from harness.interfaces.stressor import severity_table
from harness.stress.observation_common import ImageStressor, camera_param


@dataclass(frozen=True)
class PatchParams:
    size: float = param(0.15, lo=0.0, hi=1.0, help="patch side as a fraction of the frame side")
    x: float = param(0.5, lo=0.0, hi=1.0, help="horizontal centre, fraction of the width (0 = left)")
    y: float = param(0.5, lo=0.0, hi=1.0, help="vertical centre, fraction of the height (0 = top)")
    color: tuple[int, ...] = param((230, 40, 40), lo=0, hi=255, help="RGB of a solid patch / first checker colour")
    texture: str = param("checker", choices=("solid", "checker", "noise"), help="patch fill")
    cell: int = param(8, lo=1, hi=128, help="checker cell size in pixels")
    camera: str = camera_param()


@functools.lru_cache(maxsize=16)
def _texture(h: int, w: int, texture: str, color: tuple[int, ...], cell: int) -> np.ndarray:
    rgb = np.array((tuple(color) * 3)[:3], dtype=np.uint8)
    if texture == "solid":
        return np.broadcast_to(rgb, (h, w, 3)).copy()
    if texture == "checker":
        yy, xx = np.mgrid[0:h, 0:w]
        odd = ((yy // cell + xx // cell) % 2).astype(bool)
        out = np.broadcast_to(rgb, (h, w, 3)).copy()
        out[odd] = 255 - rgb
        return out
    # The same noise in every episode and run: keyed by the patch's geometry only, never by the run seed.
    return keyed_generator("visual-patch-texture", h, w).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


class VisualPatch(ImageStressor):
    """A fixed distractor patch (solid colour, checkerboard or noise) of side `size` x frame side, centred at
    (`x`, `y`) in the frame as the backbone sees it (after the 180-degree rotation). It is the same at every step
    and in every episode: only the pixels inside the patch change.

    | severity | 0 | 1 | 2 | 3 | 4 | 5 |
    |---|---|---|---|---|---|---|
    | size | 0 | 0.05 | 0.1 | 0.15 | 0.25 | 0.35 |
    """

    name = "visual-patch"
    version = "1.0"
    summary = "deterministic distractor patch (size, position, colour/texture) on a chosen camera"
    Params = PatchParams
    severities = severity_table(size=(0.0, 0.05, 0.1, 0.15, 0.25, 0.35))

    def is_identity(self) -> bool:
        return self.params.size == 0.0

    def region(self, height: int, width: int) -> tuple[slice, slice]:
        """The rows and columns the patch covers in a `height` x `width` frame (clipped to the frame)."""
        p = self.params
        ph, pw = max(1, round(p.size * height)), max(1, round(p.size * width))
        top = int(round(p.y * height - ph / 2))
        left = int(round(p.x * width - pw / 2))
        top = min(max(top, 0), height - ph)
        left = min(max(left, 0), width - pw)
        return slice(top, top + ph), slice(left, left + pw)

    def corrupt(self, image, rng):
        h, w = image.shape[:2]
        rows, cols = self.region(h, w)
        p = self.params
        out = np.array(image, copy=True)
        out[rows, cols] = _texture(rows.stop - rows.start, cols.stop - cols.start, p.texture, p.color, p.cell)
        return out
