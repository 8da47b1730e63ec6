"""Episode records (one tagged, schema-versioned JSON line each) and the run directory's files.

A record says what happened, including failures: `error` is null for an episode that ran to its end (success or
not) and `{type, message, phase, where}` otherwise; an errored episode is never a success.

    {"type": "episode", "schema_version": 1, "run_id": "...", "suite": "libero_spatial", "task_id": 0, ...,
     "arm": "unguarded", "success": true, "steps": 112, "error": null, "pair_key": "libero_spatial|t0|i3|s7|none"}

`read_records` refuses a malformed line with its line number; only a torn *last* line (a run killed mid-write) is
dropped, with a warning, so that resuming loses nothing that was written whole.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import os
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1
RECORD_TYPE = "episode"
ARMS = ("unguarded", "guarded")
# Fields that measure time (or where the backbone ran: a server's address and latencies) and so differ between
# otherwise identical runs.
TIMING_FIELDS = ("wall_s", "backbone_s", "backbone_report")
# Fields that name the run rather than describe the episode.
IDENTITY_FIELDS = ("run_id",)


class RecordError(ValueError):
    """A line of records.jsonl that is not a valid record."""


@dataclass(frozen=True)
class EpisodeRecord:
    run_id: str
    suite: str
    task_id: int
    task_name: str
    instruction: str
    original_instruction: str
    init_index: int
    seed: int
    arm: str
    guard: str | None
    backbone: str
    backbone_version: str
    privileged: bool
    stress_id: str
    success: bool
    steps: int
    max_steps: int
    wait_steps: int
    policy_queries: int
    # Backbone calls (the loop's and a guard's re-queries that ran the backbone): the compute a deployment pays.
    backbone_queries: int
    wall_s: float
    backbone_s: float
    error: dict[str, str] | None
    pair_key: str
    actions_digest: str
    # Actions outside [-1, 1] handed to the env (robosuite clips them, as in the official loop).
    out_of_bounds_actions: int = 0
    # A guard's re-queries of a deterministic backbone answered with the loop's chunk (only the stressed channels
    # drew again; no backbone compute).
    channel_redraws: int = 0
    attempt: int = 1
    # "official" init states or "fresh" placements of `init_seed` (harness.infra.init_source); `init_index` is in that space.
    init_source: str = "official"
    init_seed: int | None = None
    # The scene is one the run's guard calibration was fitted on: the pair evaluates on calibration data.
    calibration_overlap: bool = False
    # What the backbone fixed for this suite before episode one (`Backbone.suite_facts`; OFT: its statistics key).
    backbone_facts: dict[str, Any] = field(default_factory=dict)
    render: str = "on-demand"
    stress: list[dict[str, Any]] = field(default_factory=list)
    guard_report: dict[str, Any] | None = None
    trajectory: str | None = None
    backbone_report: dict[str, Any] | None = None  # what the backbone said about the episode (a server's latencies)
    type: str = RECORD_TYPE
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise RecordError(f"arm must be one of {ARMS}, got {self.arm!r}")
        if self.error is not None and self.success:
            raise RecordError("an episode with an error cannot be a success")

    @property
    def episode_key(self) -> tuple[str, int, int, int, str, str]:
        """Identifies one planned episode: (suite, task, init, seed, stress, arm)."""
        return (self.suite, self.task_id, self.init_index, self.seed, self.stress_id, self.arm)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True, allow_nan=False, default=_jsonable)

    def comparable(self) -> dict[str, Any]:
        """The record without fields that measure time or name the run: what A/A and resume comparisons use."""
        d = dataclasses.asdict(self)
        for key in TIMING_FIELDS + IDENTITY_FIELDS:
            d.pop(key, None)
        if isinstance(d.get("guard_report"), dict):
            d["guard_report"] = _drop_timing(d["guard_report"])
        return d


def _drop_timing(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_timing(v) for k, v in value.items() if not (k.endswith("_s") or k.endswith("_seconds"))}
    if isinstance(value, list):
        return [_drop_timing(v) for v in value]
    return value


def _jsonable(value: Any) -> Any:
    try:
        import numpy as np

        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, np.ndarray):
            return value.tolist()
    except ImportError:  # pragma: no cover - numpy is a dependency
        pass
    if isinstance(value, (set, tuple)):
        return list(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


_FIELDS = {f.name: f for f in dataclasses.fields(EpisodeRecord)}
_REQUIRED = [n for n, f in _FIELDS.items() if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]  # type: ignore[misc]
_TYPES: dict[str, tuple[type, ...]] = {
    "run_id": (str,), "suite": (str,), "task_id": (int,), "task_name": (str,), "instruction": (str,),
    "original_instruction": (str,), "init_index": (int,), "seed": (int,), "arm": (str,), "guard": (str, type(None)),
    "backbone": (str,), "backbone_version": (str,), "privileged": (bool,), "stress_id": (str,), "success": (bool,),
    "steps": (int,), "max_steps": (int,), "wait_steps": (int,), "policy_queries": (int,), "backbone_queries": (int,),
    "wall_s": (int, float), "backbone_s": (int, float), "error": (dict, type(None)), "pair_key": (str,),
    "actions_digest": (str,), "out_of_bounds_actions": (int,), "channel_redraws": (int,), "attempt": (int,), "init_source": (str,), "init_seed": (int, type(None)),
    "calibration_overlap": (bool,), "backbone_facts": (dict,), "render": (str,), "stress": (list,),
    "guard_report": (dict, type(None)), "trajectory": (str, type(None)), "type": (str,), "schema_version": (int,),
    "backbone_report": (dict, type(None)),
}


def record_from_dict(d: Any) -> EpisodeRecord:
    if not isinstance(d, dict):
        raise RecordError("not a JSON object")
    if d.get("type") != RECORD_TYPE:
        raise RecordError(f"type must be {RECORD_TYPE!r}, got {d.get('type')!r}")
    if "clipped_actions" in d and "out_of_bounds_actions" not in d:
        # Written before `--action-bounds pass`: the count of out-of-bounds actions under the old `clip` policy.
        d = {("out_of_bounds_actions" if k == "clipped_actions" else k): v for k, v in d.items()}
    if d.get("schema_version") != SCHEMA_VERSION:
        raise RecordError(f"schema_version {d.get('schema_version')!r} is not {SCHEMA_VERSION} (written by another version)")
    missing = [n for n in _REQUIRED if n not in d]
    if missing:
        raise RecordError(f"missing fields: {', '.join(missing)}")
    unknown = sorted(set(d) - set(_FIELDS))
    if unknown:
        raise RecordError(f"unknown fields: {', '.join(unknown)}")
    for name, value in d.items():
        types = _TYPES[name]
        if isinstance(value, bool) and bool not in types:
            raise RecordError(f"field {name}: expected {'/'.join(t.__name__ for t in types)}, got bool")
        if not isinstance(value, types):
            raise RecordError(f"field {name}: expected {'/'.join(t.__name__ for t in types)}, got {type(value).__name__}")
    return EpisodeRecord(**d)


def record_from_json(line: str) -> EpisodeRecord:
    try:
        data = json.loads(line)
    except json.JSONDecodeError as exc:
        raise RecordError(f"not valid JSON ({exc.msg} at column {exc.colno})") from None
    return record_from_dict(data)


def read_records(path: str | os.PathLike[str], *, drop_torn_tail: bool = True) -> list[EpisodeRecord]:
    """All records of a file (gzip-compressed when its name ends in .gz, as a published run's are). A malformed line
    raises `RecordError` naming its line number, except a final line without its newline (a write cut short), which
    is dropped with a warning when `drop_torn_tail`."""
    p = Path(path)
    if not p.exists():
        return []
    try:
        raw = gzip.decompress(p.read_bytes()) if p.suffix == ".gz" else p.read_bytes()
    except (OSError, EOFError) as exc:  # a truncated or corrupt .gz: one clear line, like a malformed record
        raise RecordError(f"{p}: not a readable gzip file ({exc})") from None
    if not raw:
        return []
    lines = raw.split(b"\n")
    torn = lines[-1] != b""
    body = lines if torn else lines[:-1]
    out: list[EpisodeRecord] = []
    for number, line in enumerate(body, start=1):
        is_last = number == len(body)
        if not line.strip():
            if is_last and torn:
                continue
            raise RecordError(f"{p}:{number}: empty line")
        try:
            out.append(record_from_json(line.decode("utf-8")))
        except (RecordError, UnicodeDecodeError) as exc:
            if is_last and torn and drop_torn_tail:
                warnings.warn(f"{p}:{number}: dropped a torn final line (a run was interrupted mid-write)", stacklevel=2)
                continue
            raise RecordError(f"{p}:{number}: {exc}") from None
    return out


def torn_tail_length(path: str | os.PathLike[str]) -> int:
    """Bytes after the last newline (a torn final line), 0 when the file ends cleanly."""
    p = Path(path)
    if not p.exists():
        return 0
    raw = p.read_bytes()
    if not raw or raw.endswith(b"\n"):
        return 0
    return len(raw) - (raw.rfind(b"\n") + 1)


class RecordWriter:
    """Appends records one line at a time, flushed and fsynced as each episode ends."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        tail = torn_tail_length(self.path)
        if tail:
            # A torn tail from an interrupted run: cut it so the next record starts on its own line.
            with open(self.path, "r+b") as fh:
                fh.truncate(self.path.stat().st_size - tail)
                os.fsync(fh.fileno())
        self._fh = open(self.path, "a", encoding="utf-8")

    def write(self, record: EpisodeRecord) -> None:
        self._fh.write(record.to_json() + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> "RecordWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write JSON through a temporary file and a rename, so readers never see half a file."""
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True, default=_jsonable, allow_nan=False) + "\n")


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    try:
        # mkstemp makes the file 0600; the run's files are for whoever may read the folder (umask decides).
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_records_atomic(path: str | os.PathLike[str], records: Iterable[EpisodeRecord]) -> None:
    write_text_atomic(path, "".join(r.to_json() + "\n" for r in records))


def iter_json_lines(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    for rec in read_records(path):
        yield dataclasses.asdict(rec)
