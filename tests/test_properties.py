"""Property-based tests (hypothesis) of range parsing, parameter validation and record parsing."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.pipeline.config import parse_index_list
from harness.errors import UsageError
from harness.interfaces.params import param, parse_params
from harness.results.records import RecordError, record_from_json
from tests.record_helpers import make_record


@given(st.lists(st.integers(0, 49), min_size=1, max_size=20, unique=True))
def test_index_lists_round_trip(indices):
    assert parse_index_list(",".join(map(str, indices)), what="init", upper=50) == indices


@given(st.integers(0, 49), st.integers(0, 49))
def test_ranges_expand_or_refuse(lo, hi):
    text = f"{lo}-{hi}"
    if lo <= hi:
        assert parse_index_list(text, what="init", upper=50) == list(range(lo, hi + 1))
    else:
        with pytest.raises(UsageError, match="runs backwards"):
            parse_index_list(text, what="init", upper=50)


@given(st.text(max_size=12))
def test_index_parsing_never_crashes_on_garbage(text):
    try:
        out = parse_index_list(text, what="tasks", upper=10)
    except UsageError as exc:
        assert str(exc).startswith("--tasks")
    else:
        assert all(0 <= i < 10 for i in out) and len(set(out)) == len(out)


@dataclass(frozen=True)
class P:
    p: float = param(0.1, lo=0.0, hi=1.0)
    k: int = param(2, lo=0, hi=8)
    axes: tuple[int, ...] = param((0, 1), lo=0, hi=6)
    on: bool = param(False)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_float_parameters_are_accepted_exactly_when_in_range(x):
    try:
        got = parse_params(P, {"p": repr(x)}, owner="s")
    except UsageError as exc:
        assert "s.p=" in str(exc)
        assert not (0.0 <= x <= 1.0)
    else:
        assert 0.0 <= got.p <= 1.0 and got.p == x


@given(st.integers(-20, 20))
def test_int_parameters_name_their_range(k):
    if 0 <= k <= 8:
        assert parse_params(P, {"k": str(k)}, owner="s").k == k
    else:
        with pytest.raises(UsageError, match=r"s.k=.*must be in \[0, 8\]"):
            parse_params(P, {"k": str(k)}, owner="s")


@given(st.lists(st.integers(-3, 9), min_size=1, max_size=7))
def test_tuple_parameters_check_every_element(axes):
    text = ",".join(map(str, axes))
    if all(0 <= a <= 6 for a in axes):
        assert parse_params(P, {"axes": text}, owner="s").axes == tuple(axes)
    else:
        with pytest.raises(UsageError, match="must be in"):
            parse_params(P, {"axes": text}, owner="s")


@given(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=10))
def test_unknown_parameter_names_are_refused(name):
    if name in ("p", "k", "axes", "on"):
        return
    with pytest.raises(UsageError, match="unknown parameter"):
        parse_params(P, {name: "1"}, owner="s")


record_fields = st.fixed_dictionaries(
    {},
    optional={
        "steps": st.one_of(st.integers(), st.text(), st.none(), st.booleans()),
        "success": st.one_of(st.booleans(), st.integers(), st.none()),
        "error": st.one_of(st.none(), st.dictionaries(st.text(max_size=5), st.text(max_size=5), max_size=2), st.text()),
        "arm": st.text(max_size=10),
        "extra_field": st.integers(),
    },
)


@settings(max_examples=200)
@given(record_fields)
def test_record_parsing_accepts_only_valid_records(changes):
    d = json.loads(make_record().to_json())
    d.update(changes)
    try:
        rec = record_from_json(json.dumps(d))
    except RecordError:
        return
    assert isinstance(rec.steps, int) and not isinstance(rec.steps, bool)
    assert isinstance(rec.success, bool)
    assert rec.arm in ("unguarded", "guarded")
    assert rec.error is None or isinstance(rec.error, dict)
    assert not (rec.success and rec.error is not None)
    assert "extra_field" not in changes


@given(st.text(max_size=200))
def test_record_parsing_of_arbitrary_text_only_raises_record_errors(text):
    try:
        record_from_json(text)
    except RecordError:
        pass
