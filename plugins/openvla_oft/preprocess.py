"""OpenVLA-OFT's LIBERO inputs and outputs, step by step, without TensorFlow (NumPy and Pillow only).

Each function names the official step it reproduces (moojink/openvla-oft: `experiments/robot/openvla_utils.py`,
`experiments/robot/libero/run_libero_eval.py`, `experiments/robot/robot_utils.py`). OFT ran its image steps in
TensorFlow; how far ours are from TensorFlow's, in pixel levels, is measured by `tests/test_backbone_oft.py` against
stored TensorFlow outputs and written down in `docs/backbones.md`.

The chain for one camera frame (already rotated 180 degrees by the harness, as `get_libero_image` does):

    jpeg_round_trip -> lanczos_resize(224) -> center_crop (checkpoints trained with image augmentation)
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import numpy as np
import simplejpeg
from PIL import Image

IMAGE_SIZE = 224  # OPENVLA_IMAGE_SIZE
CROP_SCALE = 0.9  # center_crop_image: crop_scale (area fraction)
JPEG_QUALITY = 95  # tf.image.encode_jpeg's default quality; its default chroma subsampling is 4:2:0
NORM_EPS = 1e-8  # normalize_proprio / _unnormalize_actions add this to (high - low)


def prompt(instruction: str) -> str:
    """The prompt of `get_vla_action`, with the instruction lower-cased."""
    return f"In: What action should the robot take to {instruction.lower()}?\nOut:"


def jpeg_round_trip(image: np.ndarray) -> np.ndarray:
    """`tf.image.encode_jpeg` (quality 95, 4:2:0) then `tf.io.decode_image`, as the RLDS dataset builder stored frames.

    Pillow's encoder writes the same coefficients as TensorFlow's (TensorFlow decodes Pillow's file to the very same
    pixels). The decoder matters: `decode_image` uses libjpeg's fast integer IDCT (JDCT_IFAST) with fancy
    upsampling, while Pillow only offers the accurate IDCT, which differs by up to 17 levels (mean 1.0) on LIBERO
    frames. simplejpeg (libjpeg-turbo) exposes both switches, and with IFAST + fancy upsampling it gives
    TensorFlow's pixels exactly.
    """
    buf = io.BytesIO()
    Image.fromarray(_rgb_uint8(image)).save(buf, format="JPEG", quality=JPEG_QUALITY, subsampling="4:2:0")
    return simplejpeg.decode_jpeg(buf.getvalue(), colorspace="RGB", fastdct=True, fastupsample=False)


def lanczos_resize(image: np.ndarray, size: int = IMAGE_SIZE) -> np.ndarray:
    """`tf.image.resize(img, (size, size), method="lanczos3", antialias=True)`, then round, clip, cast to uint8.

    TensorFlow resamples in float with a Lanczos-3 kernel stretched by the scale factor (antialias) and weights
    renormalised at the borders; Pillow's float ("F") resampler does the same, so each channel goes through it as a
    float image (Pillow's 8-bit path would add its own fixed-point rounding).
    """
    img = _rgb_uint8(image)
    if img.shape[:2] == (size, size):
        return img.copy()
    channels = []
    for c in range(3):
        plane = Image.fromarray(img[:, :, c].astype(np.float32), mode="F")
        channels.append(np.asarray(plane.resize((size, size), resample=Image.Resampling.LANCZOS), dtype=np.float32))
    out = np.stack(channels, axis=-1)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def resize_for_policy(image: np.ndarray, size: int = IMAGE_SIZE) -> np.ndarray:
    """`resize_image_for_policy`: the JPEG round trip, then the Lanczos resize."""
    return lanczos_resize(jpeg_round_trip(image), size)


def center_crop(image: np.ndarray, crop_scale: float = CROP_SCALE) -> np.ndarray:
    """`center_crop_image`: keep the central `crop_scale` of the area, resize it back (bilinear), return uint8.

    Reproduces, in float32 like TensorFlow: `convert_image_dtype` to [0, 1] (x / 255), `tf.image.crop_and_resize`
    with the box [(1-s)/2, (1-s)/2, (1+s)/2, (1+s)/2], s = sqrt(crop_scale), to the image's own size (its sampling
    grid: y = y1*(H-1) + i*(y2-y1)*(H-1)/(out-1), interpolating along x first), a clip to [0, 1], and
    `convert_image_dtype(..., uint8, saturate=True)`, which multiplies by 255.5 and truncates.
    """
    img = _rgb_uint8(image)
    height, width = img.shape[:2]
    x = img.astype(np.float32) * np.float32(1.0 / 255.0)
    side = np.float32(np.sqrt(np.float32(crop_scale)))
    lo = (np.float32(1.0) - side) / np.float32(2.0)
    hi = lo + side
    ys = _crop_grid(lo, hi, height, height)
    xs = _crop_grid(lo, hi, width, width)
    y0 = np.floor(ys).astype(np.int64)
    y1 = np.ceil(ys).astype(np.int64)
    x0 = np.floor(xs).astype(np.int64)
    x1 = np.ceil(xs).astype(np.int64)
    y_lerp = (ys - y0.astype(np.float32))[:, None, None]
    x_lerp = (xs - x0.astype(np.float32))[None, :, None]
    top_left = x[y0][:, x0]
    top_right = x[y0][:, x1]
    bottom_left = x[y1][:, x0]
    bottom_right = x[y1][:, x1]
    top = top_left + (top_right - top_left) * x_lerp
    bottom = bottom_left + (bottom_right - bottom_left) * x_lerp
    out = np.clip(top + (bottom - top) * y_lerp, 0.0, 1.0).astype(np.float32)
    return np.clip(np.trunc(out * np.float32(255.5)), 0, 255).astype(np.uint8)


def _crop_grid(lo: np.float32, hi: np.float32, in_size: int, out_size: int) -> np.ndarray:
    scale = (hi - lo) * np.float32(in_size - 1) / np.float32(out_size - 1)
    return (lo * np.float32(in_size - 1) + np.arange(out_size, dtype=np.float32) * scale).astype(np.float32)


def prepare_image(image: np.ndarray, crop: bool) -> Image.Image:
    """One camera frame as `prepare_observation` + `prepare_images_for_vla` hand it to the processor (PIL, RGB)."""
    out = resize_for_policy(image)
    if crop:
        out = center_crop(out)
    return Image.fromarray(out).convert("RGB")


def normalize_proprio(proprio: np.ndarray, stats: Mapping[str, Any]) -> np.ndarray:
    """`normalize_proprio` with BOUNDS_Q99 (LIBERO): map [q01, q99] to [-1, 1] where `mask` is set, then clip."""
    high = np.asarray(stats["q99"], dtype=np.float64)
    low = np.asarray(stats["q01"], dtype=np.float64)
    mask = np.asarray(stats.get("mask", np.ones_like(low, dtype=bool)), dtype=bool)
    p = np.asarray(proprio, dtype=np.float64)
    return np.clip(np.where(mask, 2 * (p - low) / (high - low + NORM_EPS) - 1, p), -1.0, 1.0)


def unnormalize_actions(actions: np.ndarray, stats: Mapping[str, Any]) -> np.ndarray:
    """`_unnormalize_actions` with BOUNDS_Q99: `0.5*(a+1)*(q99-q01+eps)+q01` where `mask` is set (dims 0-5 for
    LIBERO; the gripper's mask is off, so it stays in [0, 1]).

    The official checkpoint's `predict_action` applies this itself; the backbone uses it to check that the numbers it
    got back are what the checkpoint's statistics say they should be (see `OpenVLAOFT._check_unnormalised`).
    """
    high = np.asarray(stats["q99"], dtype=np.float64)
    low = np.asarray(stats["q01"], dtype=np.float64)
    mask = np.asarray(stats.get("mask", np.ones_like(low, dtype=bool)), dtype=bool)
    a = np.asarray(actions, dtype=np.float64)
    return np.where(mask, 0.5 * (a + 1) * (high - low + NORM_EPS) + low, a)


def gripper_to_env(actions: np.ndarray) -> np.ndarray:
    """`process_action` for model family openvla: gripper [0, 1] -> 2x-1 -> sign (binarize) -> negate.

    OFT trained with 1 = open; LIBERO wants -1 = open, +1 = closed. Like the original, sign(0) stays 0.
    """
    out = np.array(actions, dtype=np.float64, copy=True)
    out[..., -1] = -np.sign(2.0 * out[..., -1] - 1.0)
    return out


def _rgb_uint8(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[-1] != 3:
        # check_image_format: OFT asserts exactly this.
        raise ValueError(f"expected a uint8 HxWx3 image, got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img)
