"""Camera frames at a lower resolution, computed one way everywhere.

A policy trained on demonstrations exported at 128x128 must be evaluated on the very pixels it was trained on, so
the demonstration export (`harness.demos`) and the backbones that accept a `resize` option call this one function.
Area averaging over whole pixel blocks: exact, deterministic, and free of any image library's resampling choices
(which differ between PIL, OpenCV and torchvision, and between their versions). Sizes must divide the frame size.
"""

from __future__ import annotations

import numpy as np


def check_resize(size: int, native: int = 256) -> None:
    """Raise ValueError unless `size` is 0 (no resize) or a divisor of the native frame size."""
    if size == 0 or size == native:
        return
    if not 1 <= size < native or native % size:
        divisors = [d for d in range(8, native) if native % d == 0]
        raise ValueError(f"resize {size}: must divide the {native}-pixel frames ({', '.join(map(str, divisors))}) "
                         f"or be 0 (keep {native})")


def resize_frame(image: np.ndarray, size: int) -> np.ndarray:
    """uint8 HxWx3 -> uint8 size x size x 3, each output pixel the rounded mean of its block; size 0 keeps it."""
    img = np.asarray(image)
    if size == 0 or img.shape[0] == size:
        return img
    h, w = img.shape[:2]
    check_resize(size, h)
    if h != w:
        raise ValueError(f"resize expects square frames, got {h}x{w}")
    f = h // size
    blocks = img.reshape(size, f, size, f, img.shape[2]).astype(np.float64)
    # +0.5 then floor = round half up: the same on every platform (np.round rounds half to even)
    return np.floor(blocks.mean(axis=(1, 3)) + 0.5).astype(np.uint8)
