"""OpenPI's websocket wire format, spoken by `--backbone openpi` and `rcrm-harness serve`.

Facts of the protocol (OpenPI `packages/openpi-client`, `src/openpi/serving/websocket_policy_server.py`):
- one websocket per client, no compression; the server sends its metadata (a msgpack map) as the first frame;
- then the client sends one observation map per query and the server answers with one map holding `actions`
  (and, from OpenPI's server, `server_timing` in milliseconds); a server error arrives as a text frame;
- NumPy arrays travel as maps `{b"__ndarray__": True, b"data": raw bytes, b"dtype": dtype.str, b"shape": shape}`,
  NumPy scalars as `{b"__npgeneric__": True, b"data": value, b"dtype": dtype.str}`; object arrays are refused.

`tests/test_openpi_protocol.py` checks every frame against `openpi_client.msgpack_numpy` itself. This module is the
harness's own implementation because `openpi-client` 0.1.2 pins numpy < 2, which cannot share an environment with
lerobot 0.4.4 (its rerun-sdk and opencv need numpy >= 2); the extra installs only what the format needs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# msgpack comes with the `openpi` extra: imported where a frame is made or read, so that the core install (which
# registers `--backbone openpi` among the built-ins) loads without it.

ARRAY_TAG = b"__ndarray__"
SCALAR_TAG = b"__npgeneric__"


def _encode(value: Any) -> Any:
    if isinstance(value, (np.ndarray, np.generic)) and value.dtype.kind in "VOc":
        raise ValueError(f"cannot send a NumPy array of dtype {value.dtype} (object, void and complex are refused)")
    if isinstance(value, np.ndarray):
        return {ARRAY_TAG: True, b"data": value.tobytes(), b"dtype": value.dtype.str, b"shape": value.shape}
    if isinstance(value, np.generic):
        return {SCALAR_TAG: True, b"data": value.item(), b"dtype": value.dtype.str}
    return value


def _decode(obj: dict) -> Any:
    if ARRAY_TAG in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=tuple(obj[b"shape"]))
    if SCALAR_TAG in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def pack(value: Any) -> bytes:
    """A msgpack frame, NumPy values in OpenPI's layout (C order: `tobytes` of a non-contiguous view copies)."""
    import msgpack

    return msgpack.packb(value, default=_encode)


def unpack(frame: bytes) -> Any:
    """The inverse of `pack`. Arrays come back read-only, as views on the frame."""
    import msgpack

    return msgpack.unpackb(frame, object_hook=_decode)


def resize_with_pad(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """One HxWx3 uint8 image scaled to fit (height, width) keeping its aspect ratio, bilinear (PIL), zero-padded
    and centred: what OpenPI's LIBERO client does to each camera (`image_tools.resize_with_pad`, which replicates
    `tf.image.resize_with_pad`). An image already of that size is returned as it is."""
    from PIL import Image

    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    scale = max(w / width, h / height)
    new_w, new_h = int(w / scale), int(h / scale)
    scaled = Image.fromarray(image).resize((new_w, new_h), resample=Image.BILINEAR)
    canvas = Image.new(scaled.mode, (width, height), 0)
    canvas.paste(scaled, (max(0, (width - new_w) // 2), max(0, (height - new_h) // 2)))
    return np.asarray(canvas)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float images in [0, 1] become uint8 as OpenPI's client makes them (x255, truncated); uint8 passes."""
    if np.issubdtype(image.dtype, np.floating):
        return (255 * image).astype(np.uint8)
    return image


def jsonable(value: Any) -> Any:
    """Server metadata made fit for the manifest (bytes keys, arrays and scalars of an arbitrary server)."""
    if isinstance(value, dict):
        return {(k.decode(errors="replace") if isinstance(k, bytes) else str(k)): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist() if value.size <= 64 else f"<array {value.dtype} {list(value.shape)}>"
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return f"<{len(value)} bytes>"
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)
