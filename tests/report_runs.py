"""Constructed run directories for the statistics and report tests: real manifests, records written as files.

The manifest comes from the real `build_manifest` on a resolved config, so its protocol has every key a real run's
has; records are real `EpisodeRecord`s with chosen outcomes. Outcomes are drawn from an explicit generator.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from harness.config import RunConfig, resolve
from harness.manifest import build_manifest
from harness.records import EpisodeRecord, write_json_atomic, write_records_atomic
from harness.registry import build_registry
from harness.worker import pair_key

SUITE = "libero_spatial"


def episode(task: int, init: int, arm: str, success: bool, *, stress_id: str = "none", seed: int = 0,
            run_id: str = "constructed", guard: str = "identity", interventions: int | None = None,
            extra_queries: int = 0, error: dict | None = None) -> EpisodeRecord:
    report = None
    if arm == "guarded":
        report = {"name": guard, "version": "1.0", "privileged": False, "extra_queries": extra_queries,
                  "added_latency_s": 0.01 * extra_queries}
        if interventions is not None:
            report["interventions"] = interventions
    return EpisodeRecord(
        run_id=run_id, suite=SUITE, task_id=task, task_name=f"task_{task}", instruction=f"do task {task}",
        original_instruction=f"do task {task}", init_index=init, seed=seed, arm=arm,
        guard=guard if arm == "guarded" else None, backbone="zero", backbone_version="1.0", privileged=False,
        stress_id=stress_id, success=success and error is None, steps=100 if success else 220, max_steps=220,
        wait_steps=10, policy_queries=10 + extra_queries, backbone_queries=10 + extra_queries, wall_s=1.0,
        backbone_s=0.1, error=error, pair_key=pair_key(SUITE, task, init, seed, stress_id),
        actions_digest="0" * 32, guard_report=report,
    )


def manifest(run_id: str, *, tasks: Iterable[int], inits: Iterable[int], guard: str | None = "identity",
             seed: int = 0, stress: dict[str, list] | None = None, backbone: str = "zero") -> dict[str, Any]:
    config = RunConfig(suite=SUITE, tasks=tuple(tasks), inits=tuple(inits), backbone=backbone, guard=guard, seed=seed)
    registry = build_registry()
    m = build_manifest(["run", "--constructed"], run_id, config, resolve(config, registry), registry)
    if stress is not None:
        m["stress"] = copy.deepcopy(stress)
        m["protocol"]["stress"] = copy.deepcopy(stress)
    return m


def write_run(directory: Path, records: list[EpisodeRecord], m: dict[str, Any]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    write_json_atomic(directory / "manifest.json", m)
    write_records_atomic(directory / "records.jsonl", records)
    return directory


def paired_records(rng: np.random.Generator, *, tasks: Iterable[int], inits: Iterable[int],
                   p_unguarded: Callable[[int], float], rescue: float, harm: float, stress_id: str = "none",
                   run_id: str = "constructed", guard: str = "identity", seed: int = 0) -> list[EpisodeRecord]:
    """Paired outcomes: unguarded ~ Bernoulli(p(task)); the guard rescues a failure with prob `rescue` and breaks
    a success with prob `harm`."""
    out = []
    for t in tasks:
        for i in inits:
            u = bool(rng.random() < p_unguarded(t))
            r = rng.random()
            g = (r >= harm) if u else (r < rescue)
            iv = int(rng.integers(0, 4))
            out.append(episode(t, i, "unguarded", u, stress_id=stress_id, run_id=run_id, seed=seed))
            out.append(episode(t, i, "guarded", g, stress_id=stress_id, run_id=run_id, guard=guard, seed=seed,
                               interventions=iv, extra_queries=iv))
    return out


def sweep_stress(name: str, severities: Iterable[int]) -> dict[str, list]:
    """Manifest `stress` entries for a constructed severity sweep of one stressor."""
    return {"none": []} | {f"{name}@{s}": [{"name": name, "version": "1.0", "channel": "action", "severity": s,
                                             "params": {"sigma": 0.05 * s}, "origin": "constructed"}]
                          for s in severities}


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())
