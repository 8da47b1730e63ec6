"""Constructed run directories for the statistics and report tests: real manifests, records written as files.

The manifest comes from the real `build_manifest` on a resolved config, so its protocol has every key a real run's
has; records are real `EpisodeRecord`s with chosen outcomes. Outcomes are drawn from an explicit generator.
"""

from __future__ import annotations

import atexit
import copy
import functools
import json
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from harness.pipeline.config import RunConfig, StressCondition, resolve
from harness.pipeline.manifest import build_manifest
from harness.results.records import EpisodeRecord, write_json_atomic, write_records_atomic
from harness.interfaces.registry import build_registry
from harness.pipeline.plan import pair_key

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
        # The conditions as a real run's manifest declares them (the summary reads their labels and severities).
        m["config"]["conditions"] = [c.to_dict() for c in conditions_of(stress)]
    return m


def conditions_of(stress: dict[str, list]) -> tuple[StressCondition, ...]:
    """The `StressCondition`s behind manifest `stress` entries (constructed ones have no overrides)."""
    out = tuple(StressCondition(tuple((d["name"], d["severity"], ()) for d in desc)) for desc in stress.values())
    assert [c.stress_id for c in out] == list(stress), "constructed stress entries must be keyed by their ids"
    return out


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


# ---------------------------------------------------------------------------------------------------------------
# One real tiny run shared by the report and video tests (module-level cache: fixtures imported into two test
# modules would run twice).

REAL_RUN_ARGS = ("--suite", "spatial", "--backbone", "zero", "--tasks", "0", "--episodes", "1", "--guard", "on",
                 "--video", "1", "--max-steps", "20", "--workers", "1", "--no-progress")
REAL_RUN_STEPS = 20


@functools.cache
def real_run() -> Path:
    """A real paired LIBERO-Spatial run (zero backbone, task 0, init 0, `--guard on`, videos of both arms)."""
    from tests.conftest import run_cli

    root = Path(tempfile.mkdtemp(prefix="rcrm-report-real-"))
    atexit.register(shutil.rmtree, root, True)
    out = root / "run"
    proc = run_cli(*REAL_RUN_ARGS, "--out", str(out), timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars")


def chromium(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run headless Chromium with a throwaway profile."""
    assert CHROMIUM is not None, "Chromium is missing: ./setup.sh --all installs it (Debian package `chromium`)"
    with tempfile.TemporaryDirectory(prefix="rcrm-chromium-") as profile:
        return subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=timeout)


def independent_summary(records_path: Path, resamples: int = 10000) -> dict[str, Any]:
    """Statistics recomputed from records.jsonl with json, numpy and statsmodels only (no harness code): the check
    that the report's numbers are what the records say. Keeps the last attempt of each episode."""
    from statsmodels.stats.contingency_tables import mcnemar
    from statsmodels.stats.proportion import proportion_confint

    last: dict[tuple, dict] = {}
    for line in Path(records_path).read_text().splitlines():
        r = json.loads(line)
        key = (r["suite"], r["task_id"], r["init_index"], r["seed"], r["stress_id"], r["arm"])
        if key not in last or r["attempt"] >= last[key]["attempt"]:
            last[key] = r
    out: dict[str, Any] = {}
    for sid in dict.fromkeys(r["stress_id"] for r in last.values()):
        recs = [r for r in last.values() if r["stress_id"] == sid]
        entry: dict[str, Any] = {"arms": {}}
        for arm in ("unguarded", "guarded"):
            a = [r for r in recs if r["arm"] == arm]
            if not a:
                continue
            k = sum(r["success"] for r in a)
            entry["arms"][arm] = {"successes": k, "episodes": len(a),
                                  "wilson": list(proportion_confint(k, len(a), alpha=0.05, method="wilson")),
                                  "per_task": {}}
            for t in sorted({r["task_id"] for r in a}):
                at = [r for r in a if r["task_id"] == t]
                kt = sum(r["success"] for r in at)
                entry["arms"][arm]["per_task"][str(t)] = {
                    "successes": kt, "episodes": len(at),
                    "wilson": list(proportion_confint(kt, len(at), alpha=0.05, method="wilson"))}
        if len(entry["arms"]) == 2:
            u = {r["pair_key"]: r for r in recs if r["arm"] == "unguarded"}
            g = {r["pair_key"]: r for r in recs if r["arm"] == "guarded"}
            assert set(u) == set(g)
            keys = sorted(u)
            su = np.array([u[k]["success"] for k in keys], dtype=int)
            sg = np.array([g[k]["success"] for k in keys], dtype=int)
            tasks = np.array([u[k]["task_id"] for k in keys])
            b, c = int(((sg == 1) & (su == 0)).sum()), int(((su == 1) & (sg == 0)).sum())
            both = int(((sg == 1) & (su == 1)).sum())
            table = np.array([[both, c], [b, len(keys) - both - b - c]])
            p = mcnemar(table, exact=True).pvalue if b + c else 1.0
            # percentile interval of a stratified paired bootstrap, drawn with numpy directly
            rng = np.random.default_rng(0)
            boots = np.zeros(resamples)
            for t in np.unique(tasks):
                d = (sg - su)[tasks == t].astype(float)
                boots += len(d) / len(keys) * d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1)
            entry["paired"] = {"pairs": len(keys), "both_succeed": both, "guarded_only": b, "unguarded_only": c,
                               "difference": (b - c) / len(keys), "mcnemar_p": float(p),
                               "percentile": list(np.quantile(boots, [0.025, 0.975]))}
        out[sid] = entry
    return out
