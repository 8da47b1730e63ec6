"""The wire decoder (`harness.serving.wire.unpack`) against generated frames: a well-formed frame comes back as it was sent
(by the harness's codec and by OpenPI's own), and a malformed one (random bytes, a mutated frame, an array map that
lies about its dtype or shape, nesting or sizes past the limits) raises `WireError` and nothing else. The live
server's side of the same attacks is tests/test_serve_hostile.py."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from openpi_client import msgpack_numpy

from harness.serving import wire
from harness.serving.wire import ARRAY_TAG, SCALAR_TAG, WireError

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FEWER = settings(FUZZ, max_examples=100)  # these generate arrays, the slow part
NUMERIC = [np.dtype(t) for t in ("?", "i1", "i2", "<i4", ">i8", "u1", "<u2", "u4", "<u8", "<f2", ">f4", "<f8")]
REFUSED = ["|O", "O", "object", "|V8", "V0", "<U4", "|S3", "<M8[ns]", "<m8", "<c16", "f8,i4", "(2,)f8", "", "zz",
           "int" * 10, "[('a','O')]"]

arrays = st.sampled_from(NUMERIC).flatmap(
    lambda dtype: hnp.arrays(dtype, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4),
                             elements=hnp.from_dtype(dtype, allow_nan=False)))
scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(allow_nan=False),
                    st.text(max_size=8), st.binary(max_size=8),
                    st.sampled_from([np.int8(-3), np.uint16(7), np.float32(0.5), np.bool_(True), np.int64(-2**40)]))
values = st.recursive(st.one_of(scalars, arrays),
                      lambda inner: st.one_of(st.lists(inner, max_size=4),
                                              st.dictionaries(st.text(max_size=6), inner, max_size=4)),
                      max_leaves=12)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    if isinstance(a, np.generic):
        return type(a) is type(b) and a == b
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _safe(value) -> None:
    """What a decoded value may hold: plain msgpack values and numeric NumPy values, usable as numbers."""
    if isinstance(value, dict):
        for k, v in value.items():
            assert isinstance(k, (str, bytes))
            _safe(v)
    elif isinstance(value, list):
        for v in value:
            _safe(v)
    elif isinstance(value, (np.ndarray, np.generic)):
        assert value.dtype.kind in "biuf"
        np.asarray(value, dtype=np.float64).sum()  # an object array made from a peer's bytes would crash here
    else:
        assert value is None or isinstance(value, (bool, int, float, str, bytes))


def _decode_or_refuse(frame: bytes):
    """Either a safe value or `WireError`; any other exception fails the test."""
    try:
        value = wire.unpack(frame)
    except WireError as exc:
        assert str(exc) and len(str(exc)) < 300  # one short line naming the rule
        return None
    _safe(value)
    return value


@FEWER
@given(values)
def test_well_formed_frames_round_trip_both_codecs(value):
    assert _same(wire.unpack(wire.pack(value)), value)
    assert _same(wire.unpack(msgpack_numpy.packb(value)), value)


@FUZZ
@given(st.binary(max_size=256))
def test_random_bytes_decode_or_raise_wire_error(frame):
    _decode_or_refuse(frame)


@FEWER
@given(values, st.lists(st.tuples(st.integers(0, 2**16), st.integers(0, 255), st.sampled_from("fid")), min_size=1,
                        max_size=6))
def test_mutated_frames_decode_or_raise_wire_error(value, edits):
    frame = bytearray(wire.pack(value))
    for where, byte, how in edits:
        i = where % (len(frame) + 1)
        if how == "f" and i < len(frame):
            frame[i] = byte
        elif how == "i":
            frame.insert(i, byte)
        elif frame:
            del frame[min(i, len(frame) - 1):]
    _decode_or_refuse(bytes(frame))


shapes = st.lists(st.one_of(st.integers(-5, 12), st.integers(2**31, 2**63 - 1), st.booleans(), st.floats(0, 4),
                            st.text(max_size=2)), max_size=5)


@FUZZ
@given(st.binary(max_size=64), st.one_of(st.sampled_from(REFUSED + [d.str for d in NUMERIC]), st.text(max_size=20),
                                         st.integers(-2**63, 2**63 - 1), st.none()),
       st.one_of(shapes, st.integers(-2**63, 2**63 - 1), st.none()), st.sampled_from([True, 1, False, "yes"]),
       st.dictionaries(st.binary(min_size=1, max_size=3), st.integers(0, 9), max_size=1))
def test_an_array_map_that_lies_is_refused(data, dtype, shape, tag, extra):
    obj = {ARRAY_TAG: tag, b"data": data, b"dtype": dtype, b"shape": shape} | extra
    value = _decode_or_refuse(msgpack.packb(obj))
    if value is None:
        return
    # Decoded: then every rule held, and the array is exactly what the map said.
    assert tag is True and not extra and isinstance(value, np.ndarray)
    assert isinstance(dtype, str) and np.dtype(dtype).kind in "biuf"
    assert all(type(n) is int and n >= 0 for n in shape)
    assert list(value.shape) == shape and math.prod(shape) * value.dtype.itemsize == len(data)


@pytest.mark.parametrize("dtype", REFUSED)
def test_every_non_numeric_dtype_is_refused_by_name(dtype):
    with pytest.raises(WireError, match="dtype"):
        wire.unpack(msgpack.packb({ARRAY_TAG: True, b"data": b"A" * 8, b"dtype": dtype, b"shape": [1]}))
    with pytest.raises(WireError, match="dtype"):
        wire.unpack(msgpack.packb({SCALAR_TAG: True, b"data": 1, b"dtype": dtype}))


def test_a_shape_that_lies_about_the_data_names_both_sizes():
    frame = msgpack.packb({ARRAY_TAG: True, b"data": b"\0" * 8, b"dtype": "<f8", b"shape": [1_000_000]})
    with pytest.raises(WireError, match=r"needs 8000000 bytes, data has 8"):
        wire.unpack(frame)
    with pytest.raises(WireError, match="non-negative"):
        wire.unpack(msgpack.packb({ARRAY_TAG: True, b"data": b"", b"dtype": "<f8", b"shape": [-1, 0]}))


@given(st.integers(1, 3000), st.sampled_from("lm"))
@settings(max_examples=60, deadline=None)
def test_nesting_is_bounded(depth, kind):
    frame = (b"\x91" if kind == "l" else b"\x81\xa1k") * depth + b"\x01"
    if depth <= wire.MAX_DEPTH:
        _safe(wire.unpack(frame))
    else:
        with pytest.raises(WireError, match="nesting deeper than"):
            wire.unpack(frame)


def test_map_list_and_total_sizes_are_bounded():
    wire.unpack(msgpack.packb({str(i): i for i in range(wire.MAX_MAP_LEN)}))
    with pytest.raises(WireError, match="max_map_len"):
        wire.unpack(msgpack.packb({str(i): i for i in range(wire.MAX_MAP_LEN + 1)}))
    with pytest.raises(WireError, match="max_array_len"):
        wire.unpack(msgpack.packb([0] * (wire.MAX_ARRAY_LEN + 1)))
    # Empty lists: one byte each on the wire, a Python object each in memory.
    with pytest.raises(WireError, match=f"more than {wire.MAX_ITEMS}"):
        wire.unpack(msgpack.packb([[[]] * 60_000] * 2))
    with pytest.raises(WireError, match="extension"):
        wire.unpack(msgpack.packb(msgpack.ExtType(5, b"x")))
    with pytest.raises(WireError, match="binary"):
        wire.unpack("a text frame")


def test_scalars_must_fit_their_dtype():
    assert wire.unpack(msgpack.packb({SCALAR_TAG: True, b"data": 255, b"dtype": "|u1"})) == np.uint8(255)
    with pytest.raises(WireError, match="does not fit"):
        wire.unpack(msgpack.packb({SCALAR_TAG: True, b"data": 256, b"dtype": "|u1"}))
    with pytest.raises(WireError, match="scalar data"):
        wire.unpack(msgpack.packb({SCALAR_TAG: True, b"data": b"\x01", b"dtype": "|u1"}))


def test_the_encoder_refuses_what_the_decoder_refuses():
    for value in (np.array([object()]), np.array(["text"]), np.zeros(2, complex), np.datetime64("2020-01-01")):
        with pytest.raises(WireError, match="cannot send"):
            wire.pack({"v": value})
