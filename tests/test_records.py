"""Records round-trip through their schema; malformed lines are reported with their line number."""

from __future__ import annotations

import dataclasses
import json
import warnings

import pytest

from harness.results.records import (
    RecordError,
    RecordWriter,
    read_records,
    record_from_json,
    torn_tail_length,
    write_json_atomic,
)
from tests.record_helpers import make_record


def test_round_trip():
    rec = make_record(guard_report={"interventions": 1, "decisions": [{"step": 3}]})
    assert record_from_json(rec.to_json()) == rec
    data = json.loads(rec.to_json())
    assert data["type"] == "episode" and data["schema_version"] == 1


def test_an_error_is_never_a_success():
    with pytest.raises(RecordError, match="cannot be a success"):
        make_record(success=True, error={"type": "RuntimeError", "message": "x"})


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.pop("success"), "missing fields: success"),
        (lambda d: d.update(type="manifest"), "type must be"),
        (lambda d: d.update(schema_version=99), "schema_version 99"),
        (lambda d: d.update(steps="12"), "field steps: expected int"),
        (lambda d: d.update(success=1), "field success: expected bool"),
        (lambda d: d.update(task_id=True), "field task_id: expected int, got bool"),
        (lambda d: d.update(surprise=1), "unknown fields: surprise"),
        (lambda d: d.update(arm="left"), "arm must be one of"),
    ],
)
def test_malformed_records_are_refused(mutate, message):
    d = json.loads(make_record().to_json())
    mutate(d)
    with pytest.raises(RecordError, match=message):
        record_from_json(json.dumps(d))


def test_malformed_line_is_reported_with_its_number(tmp_path):
    path = tmp_path / "records.jsonl"
    good = make_record().to_json()
    path.write_text(good + "\n" + "{not json\n" + good + "\n")
    with pytest.raises(RecordError, match=r"records.jsonl:2: not valid JSON"):
        read_records(path)


def test_torn_last_line_is_dropped_with_a_warning_and_cut_before_appending(tmp_path):
    path = tmp_path / "records.jsonl"
    first = make_record(init_index=0)
    second = make_record(init_index=1)
    path.write_text(first.to_json() + "\n" + second.to_json()[:40])
    assert torn_tail_length(path) == 40
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert read_records(path) == [first]
    assert any("torn final line" in str(w.message) for w in caught)
    with RecordWriter(path) as writer:
        writer.write(second)
    assert read_records(path) == [first, second]
    assert path.read_text().count("\n") == 2


def test_a_torn_line_in_the_middle_is_an_error(tmp_path):
    path = tmp_path / "records.jsonl"
    path.write_text(make_record().to_json()[:30] + "\n" + make_record().to_json() + "\n")
    with pytest.raises(RecordError, match=":1:"):
        read_records(path)


def test_comparable_ignores_only_timing():
    a = make_record(wall_s=1.0, guard_report={"added_latency_s": 0.2, "interventions": 1})
    b = make_record(wall_s=9.0, guard_report={"added_latency_s": 0.7, "interventions": 1})
    assert a.comparable() == b.comparable()
    c = dataclasses.replace(b, steps=12)
    assert a.comparable() != c.comparable()


def test_atomic_json_write_leaves_no_temporary_files(tmp_path):
    write_json_atomic(tmp_path / "summary.json", {"a": 1})
    write_json_atomic(tmp_path / "summary.json", {"a": 2})
    assert json.loads((tmp_path / "summary.json").read_text()) == {"a": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]
