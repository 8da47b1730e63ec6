"""A run directory read for reporting: its manifest, final records and their summary, recomputed.

`check`, `compare`, `audit` and `report` all read runs through `load_run`, so they see the same records and the same
statistics as `summary.json`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.pipeline.config import StressCondition
from harness.pipeline.plan import final_records, plan
from harness.results.records import EpisodeRecord, RecordError, read_records
from harness.results.stats import DEFAULT_MARGIN
from harness.results.summary import summarize


@dataclass
class RunData:
    directory: Path
    manifest: dict[str, Any]
    records: list[EpisodeRecord]
    summary: dict[str, Any]

    @property
    def run_id(self) -> str:
        return str(self.manifest.get("run_id") or self.directory.name)

    @property
    def protocol(self) -> dict[str, Any]:
        return self.manifest.get("protocol", {})

    @property
    def planned_episodes(self) -> int | None:
        """Every episode the run's command planned, from its manifest; None for a manifest that holds no config."""
        from harness.api.session import config_from_manifest  # the run machinery: only when a run is read

        try:
            return len(plan(config_from_manifest(self.manifest)))
        except (ValueError, KeyError, TypeError):
            return None

    def unfinished_note(self, name: str | None = None) -> str | None:
        """One line when the run holds fewer episodes than it planned (still running, or stopped before its end):
        whatever reads it then judges the episodes written so far. None for a complete run."""
        planned = self.planned_episodes
        if planned is None or len(self.records) >= planned:
            return None
        return (f"{name or self.directory} holds {len(self.records)} of its {planned} planned episodes (still running, "
                "or stopped: resume it with --resume): only those are read, and a loaded checkpoint's digest is "
                "recorded in its manifest when the run ends")


class RunDirError(ValueError):
    """A directory that is not a readable run (no manifest, malformed records)."""


def records_path(directory: Path) -> Path:
    """records.jsonl, or records.jsonl.gz where only the compressed records are kept (a published run)."""
    plain, packed = directory / "records.jsonl", directory / "records.jsonl.gz"
    return packed if packed.exists() and not plain.exists() else plain


def load_run_or_summary(directory: str | os.PathLike[str], **kwargs: Any) -> RunData:
    """`load_run` where the run has records; for a published run too large to keep them, its manifest and the
    summary.json the run wrote (then `records` is empty, and nothing is recomputed)."""
    d = Path(directory)
    if records_path(d).exists() or not (d / "summary.json").exists():
        return load_run(d, **kwargs)
    return RunData(d, _read_json(d / "manifest.json"), [], _read_json(d / "summary.json"))


def _read_json(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise RunDirError(f"{path.parent} is not a run directory (no {path.name})")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{path} is not valid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise RunDirError(f"{path} holds no JSON object")
    return data


def load_run(directory: str | os.PathLike[str], *, margin: float = DEFAULT_MARGIN, n_resamples: int | None = None,
             with_summary: bool = True) -> RunData:
    """Manifest, final records and (unless `with_summary` is false) their summary, recomputed."""
    d = Path(directory)
    manifest_path = d / "manifest.json"
    manifest = _read_json(manifest_path)
    try:
        records = final_records(read_records(records_path(d)))
    except RecordError as exc:
        raise RunDirError(str(exc)) from None
    if not records:
        raise RunDirError(f"{d} has no records yet")
    summary: dict[str, Any] = {}
    if with_summary:
        kwargs: dict[str, Any] = {"margin": margin}
        if n_resamples is not None:
            kwargs["n_resamples"] = n_resamples
        try:
            conditions = StressCondition.all_from_config(manifest.get("config", {}))
        except (ValueError, KeyError, TypeError) as exc:
            raise RunDirError(f"{manifest_path} has an unreadable stress condition ({exc})") from None
        summary = summarize(records, stress_conditions=conditions, **kwargs)
    return RunData(d, manifest, records, summary)
