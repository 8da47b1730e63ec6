"""OpenPI's websocket wire format, spoken by `--backbone openpi` and `rcrm-harness serve`.

Facts of the protocol (OpenPI `packages/openpi-client`, `src/openpi/serving/websocket_policy_server.py`):
- one websocket per client, no compression; the server sends its metadata (a msgpack map) as the first frame;
- then the client sends one observation map per query and the server answers with one map holding `actions`
  (and, from OpenPI's server, `server_timing` in milliseconds); a server error arrives as a text frame;
- NumPy arrays travel as maps `{b"__ndarray__": True, b"data": raw bytes, b"dtype": dtype.str, b"shape": shape}`,
  NumPy scalars as `{b"__npgeneric__": True, b"data": value, b"dtype": dtype.str}`; object arrays are refused.

Both ends decode a frame as untrusted (`unpack`): only numeric and boolean dtypes, shapes whose entries are
non-negative and whose product times the item size is the data's length, bounded nesting, map, list and total
sizes, no msgpack extension types. A frame that breaks a rule raises `WireError`, whose message names the rule;
`expect` and `expect_array` type-check the keys a protocol knows. The byte size of a frame is bounded before it is
read, by the websocket's `max_size` (`serve --max-frame-mb`, the client's `max_frame_mb`).

`tests/test_openpi_protocol.py` checks every frame against `openpi_client.msgpack_numpy` itself. This module is the
harness's own implementation because `openpi-client` 0.1.2 pins numpy < 2, which cannot share an environment with
lerobot 0.4.4 (its rerun-sdk and opencv need numpy >= 2); the extra installs only what the format needs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# msgpack comes with the `openpi` extra: imported where a frame is made or read, so that the core install (which
# registers `--backbone openpi` among the built-ins) loads without it.

ARRAY_TAG = b"__ndarray__"
SCALAR_TAG = b"__npgeneric__"
ARRAY_KEYS = frozenset({ARRAY_TAG, b"data", b"dtype", b"shape"})
SCALAR_KEYS = frozenset({SCALAR_TAG, b"data", b"dtype"})
NUMERIC_KINDS = "biuf"  # bool, signed, unsigned, float: what actions, frames and states are made of

# What one frame may hold, whoever sent it. A frame's byte size is bounded by the websocket (`max_size`); these
# bound what a small frame can make the decoder build: an empty list is one byte on the wire and ~56 in memory.
MAX_DEPTH = 32  # maps and lists inside each other (a harness request is 4 deep, a server's metadata ~6)
MAX_MAP_LEN = 1024  # entries of one map
MAX_ARRAY_LEN = 65_536  # entries of one list
MAX_ITEMS = 100_000  # containers and their entries, summed over the frame
MAX_DIMS = 32  # NumPy's own limit is 64
MAX_DTYPE_LEN = 16


class WireError(ValueError):
    """A frame that breaks a rule of the wire format (or of a protocol's keys): the message names the rule."""


def numeric_dtype(text: Any, what: str = "dtype") -> np.dtype:
    """The NumPy dtype `text` names, if it is a plain numeric or boolean one (no object, string, void, structured,
    sub-array, datetime or complex dtype: an object array made from a peer's bytes is a pointer the peer chose)."""
    if not isinstance(text, str) or not 0 < len(text) <= MAX_DTYPE_LEN:
        raise WireError(f"{what} must be a dtype string of at most {MAX_DTYPE_LEN} characters")
    try:
        dtype = np.dtype(text)
    except Exception:  # noqa: BLE001 - whatever NumPy makes of a peer's string, it is not a dtype we accept
        raise WireError(f"{what} {text!r} is not a NumPy dtype") from None
    if dtype.kind not in NUMERIC_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise WireError(f"{what} {text!r} is not numeric or boolean")
    return dtype


def _encode(value: Any) -> Any:
    if isinstance(value, (np.ndarray, np.generic)):
        numeric_dtype(value.dtype.str, f"cannot send a NumPy value of dtype {value.dtype}:")
    if isinstance(value, np.ndarray):
        return {ARRAY_TAG: True, b"data": value.tobytes(), b"dtype": value.dtype.str, b"shape": value.shape}
    if isinstance(value, np.generic):
        return {SCALAR_TAG: True, b"data": value.item(), b"dtype": value.dtype.str}
    return value


def _array(obj: dict) -> np.ndarray:
    if set(obj) != ARRAY_KEYS or obj[ARRAY_TAG] is not True:
        raise WireError("an array map holds exactly __ndarray__ (true), data, dtype and shape")
    data, shape = obj[b"data"], obj[b"shape"]
    if not isinstance(data, bytes):
        raise WireError("array data must be bytes")
    dtype = numeric_dtype(obj[b"dtype"], "array dtype")
    if not isinstance(shape, list) or len(shape) > MAX_DIMS:
        raise WireError(f"array shape must be a list of at most {MAX_DIMS} entries")
    if not all(type(n) is int and n >= 0 for n in shape):
        raise WireError("array shape entries must be non-negative integers")
    need = math.prod(shape) * dtype.itemsize  # Python integers: no overflow
    if need != len(data):
        raise WireError(f"array shape {shape} of {dtype.str} needs {need} bytes, data has {len(data)}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _scalar(obj: dict) -> np.generic:
    if set(obj) != SCALAR_KEYS or obj[SCALAR_TAG] is not True:
        raise WireError("a scalar map holds exactly __npgeneric__ (true), data and dtype")
    data = obj[b"data"]
    dtype = numeric_dtype(obj[b"dtype"], "scalar dtype")
    if not isinstance(data, (bool, int, float)):
        raise WireError("scalar data must be a number or a boolean")
    try:
        return dtype.type(data)
    except (OverflowError, ValueError, TypeError):
        raise WireError(f"scalar {data!r} does not fit dtype {dtype.str}") from None


def _restore(value: Any, depth: int) -> Any:
    """The decoded tree with NumPy values in place of their maps, every value checked against the rules."""
    if value is None or isinstance(value, (bool, int, float, str, bytes)):
        return value
    if depth >= MAX_DEPTH:
        raise WireError(f"nesting deeper than {MAX_DEPTH}")
    if isinstance(value, dict):
        if ARRAY_TAG in value:
            return _array(value)
        if SCALAR_TAG in value:
            return _scalar(value)
        return {k: _restore(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        return [_restore(v, depth + 1) for v in value]
    raise WireError(f"{type(value).__name__} values are refused (msgpack extension types)")


def pack(value: Any) -> bytes:
    """A msgpack frame, NumPy values in OpenPI's layout (C order: `tobytes` of a non-contiguous view copies)."""
    import msgpack

    return msgpack.packb(value, default=_encode)


def unpack(frame: bytes) -> Any:
    """The inverse of `pack`, for a frame from anyone: anything but a well-formed frame raises `WireError` naming
    the broken rule. Arrays come back read-only, as views on the frame."""
    import msgpack

    if not isinstance(frame, (bytes, bytearray, memoryview)):
        raise WireError(f"a frame is binary, got {type(frame).__name__}")
    items = 0

    def count(container: Any) -> Any:  # called as each map or list is complete: bounds what the frame builds
        nonlocal items
        items += len(container) + 1
        if items > MAX_ITEMS:
            raise WireError(f"more than {MAX_ITEMS} maps, lists and entries")
        return container

    def no_extensions(code: int, data: bytes) -> Any:
        raise WireError("msgpack extension types are refused")

    try:
        tree = msgpack.unpackb(frame, object_hook=count, list_hook=count, ext_hook=no_extensions,
                               max_map_len=MAX_MAP_LEN, max_array_len=MAX_ARRAY_LEN)
    except WireError:
        raise
    except msgpack.StackError:
        raise WireError(f"nesting deeper than {MAX_DEPTH}") from None
    except ValueError as exc:  # msgpack's own: truncated, extra data, a length over a limit, a bad map key
        raise WireError(f"not a valid msgpack frame ({type(exc).__name__}: {str(exc)[:80] or 'malformed'})") from None
    except Exception as exc:  # noqa: BLE001 - a peer's bytes may trip anything inside the C decoder
        raise WireError(f"not a valid msgpack frame ({type(exc).__name__})") from None
    return _restore(tree, 0)


# -- known keys -----------------------------------------------------------------------------------------------------
def expect(value: Any, types: type | tuple[type, ...], what: str) -> Any:
    """`value` if it is one of `types` (a bool is not an int here), else a `WireError` naming `what`."""
    types = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool) and bool not in types:
        ok = False
    else:
        ok = isinstance(value, types)
    if not ok:
        names = " or ".join("map" if t is dict else "list" if t is list else t.__name__ for t in types)
        raise WireError(f"{what} must be {names}, got {type(value).__name__}")
    return value


def expect_array(value: Any, what: str, *, ndim: int | None = None, kinds: str = NUMERIC_KINDS,
                 finite: bool = False) -> np.ndarray:
    """A decoded NumPy array with `ndim` dimensions and a dtype of `kinds` (and all finite), or a `WireError`."""
    if not isinstance(value, np.ndarray):
        raise WireError(f"{what} must be an array, got {type(value).__name__}")
    if value.dtype.kind not in kinds:
        raise WireError(f"{what} must have a dtype of kind {kinds!r}, got {value.dtype.str}")
    if ndim is not None and value.ndim != ndim:
        raise WireError(f"{what} must have {ndim} dimension(s), got shape {tuple(value.shape)}")
    if finite and value.dtype.kind == "f" and not np.all(np.isfinite(value)):
        raise WireError(f"{what} holds NaN or infinite values")
    return value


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
