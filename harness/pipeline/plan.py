"""The episode plan of a run: which episodes there are, in which order, and which of them still have to run.

The plan is (stress condition, task, init state, arm), in that nesting; an episode's place in it is its `index`,
the final order of records.jsonl, so the file is the same for any number of workers and for a resumed run. Records
are appended as episodes finish; `finalize_records` rewrites the file in plan order when the run ends.

A crashed attempt with retries left does not settle its episode (`is_final`); `pending` gives the planned episodes
without a settling record, with the attempt number to use, and `final_records` the last attempt of each episode,
which is what statistics count.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from harness.pipeline.config import RunConfig
from harness.infra.init_source import OFFICIAL, init_token
from harness.results.records import EpisodeRecord, read_records, write_records_atomic

# Errors that say the worker, not the episode, failed: the episode is tried again (`--retries`).
RETRYABLE_ERRORS = ("WorkerCrashed",)


@dataclass(frozen=True)
class EpisodeSpec:
    """One planned episode. `index` is its place in the run's plan (the final order of records.jsonl)."""

    index: int
    task_id: int
    init_index: int
    arm: str
    stress_id: str
    attempt: int = 1

    @property
    def key(self) -> tuple[int, int, str, str]:
        return (self.task_id, self.init_index, self.stress_id, self.arm)

    @property
    def pair(self) -> tuple[int, int, str]:
        """What the arms of one pair share: they are compared with each other, so they run together."""
        return (self.task_id, self.init_index, self.stress_id)

    def next_attempt(self) -> EpisodeSpec:
        return dataclasses.replace(self, attempt=self.attempt + 1)


def pair_key(suite: str, task_id: int, init_index: int, seed: int, stress_id: str, init_source: str = OFFICIAL,
             init_seed: int | None = None) -> str:
    """The record's `pair_key`: the scene and stress realisation both arms of a pair share."""
    return f"{suite}|t{task_id}|{init_token(init_source, init_index, init_seed)}|s{seed}|{stress_id}"


def plan(config: RunConfig) -> list[EpisodeSpec]:
    """Every episode of the run, in its final order."""
    out: list[EpisodeSpec] = []
    for condition in config.conditions:
        for task_id in config.tasks:
            for init_index in config.inits:
                for arm in config.arms:
                    out.append(EpisodeSpec(len(out), task_id, init_index, arm, condition.stress_id))
    return out


def pair_groups(todo: list[EpisodeSpec]) -> dict[int, list[list[EpisodeSpec]]]:
    """The episodes to run, by task (in plan order), as groups that keep the arms of a pair together: the unit of
    work a scheduler hands out (a worker keeps one task's env warm across the groups of that task)."""
    by_task: dict[int, list[list[EpisodeSpec]]] = {}
    for spec in todo:
        groups = by_task.setdefault(spec.task_id, [])
        if groups and groups[-1][0].pair == spec.pair:
            groups[-1].append(spec)
        else:
            groups.append([spec])
    return by_task


def max_attempts(config: RunConfig) -> int:
    return 1 + max(config.retries, 0)


def is_final(record: EpisodeRecord, max_attempts: int) -> bool:
    """A record that settles its episode (a crashed attempt with retries left does not)."""
    if record.error is None:
        return True
    return record.error.get("type") not in RETRYABLE_ERRORS or record.attempt >= max_attempts


def final_records(records: Iterable[EpisodeRecord]) -> list[EpisodeRecord]:
    """The last attempt of every episode: what statistics count."""
    last: dict[tuple, EpisodeRecord] = {}
    for r in records:
        k = r.episode_key
        if k not in last or r.attempt >= last[k].attempt:
            last[k] = r
    return list(last.values())


def pending(config: RunConfig, existing: list[EpisodeRecord]) -> list[EpisodeSpec]:
    """Planned episodes that have no settling record yet (with the attempt number to use)."""
    limit = max_attempts(config)
    settled: set[tuple] = set()
    attempts: dict[tuple, int] = {}
    for r in existing:
        key = (r.task_id, r.init_index, r.stress_id, r.arm)
        attempts[key] = max(attempts.get(key, 0), r.attempt)
        if is_final(r, limit):
            settled.add(key)
    return [dataclasses.replace(spec, attempt=attempts.get(spec.key, 0) + 1)
            for spec in plan(config) if spec.key not in settled]


def finalize_records(config: RunConfig, records_path: Path) -> list[EpisodeRecord]:
    """Rewrite records.jsonl in plan order (attempts in order) and return the records."""
    records = read_records(records_path)
    order = {spec.key: spec.index for spec in plan(config)}
    records.sort(key=lambda r: (order.get((r.task_id, r.init_index, r.stress_id, r.arm), 1 << 30), r.attempt))
    write_records_atomic(records_path, records)
    return records
