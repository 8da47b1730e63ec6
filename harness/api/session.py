"""One `rcrm-harness run`: validate everything, prepare the run directory, execute, finalise.

Nothing is written until every name, range and option has been checked; a bad input exits 2 with one line and
leaves any existing run directory untouched.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import json
import os
import sys
import warnings
from pathlib import Path
from collections.abc import Iterator
from typing import Any

from harness.pipeline.config import Resolved, RunConfig, condition_reach, resolve
from harness.errors import UsageError
from harness.infra.gl import ensure_gl
from harness.pipeline.manifest import build_manifest, protocol_differences
from harness.results.progress import Progress
from harness.interfaces.reach import DOES_NOT_REACH, warning_lines
from harness.results.records import EpisodeRecord, RecordError, read_records, write_json_atomic
from harness.interfaces.registry import Registry
from harness.pipeline.shared_model import SharedModel, gpu_count, start_shared_model, uses_shared_model
from harness.pipeline.executors import RunAborted, make_executor
from harness.pipeline.plan import finalize_records, final_records, pending, plan
from harness.results.summary import summarize

RESULTS_ROOT = Path("results")
INTERRUPTED = object()


def default_run_id(config: RunConfig) -> str:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    guard = "paired" if config.guard else "unguarded"
    stress = config.conditions[0].slug
    if len(config.conditions) > 1:
        stress += "-sweep"
    return f"{stamp}-{config.suite}-{config.backbone}-{stress}-{guard}"


def check_backbone(resolved: Resolved) -> None:
    cls = resolved.backbone_entry.cls
    missing = cls.available()
    if missing:
        raise UsageError(f"backbone '{cls.name}' cannot load here: {missing}")
    cls.check_params(resolved.backbone_params)
    if resolved.guard_entry is not None:
        resolved.guard_entry.cls.check_params(resolved.guard_params, resolved.config.calibration)


def check_writable_dir(path: Path, flag: str = "--out", given: Path | None = None) -> None:
    """One line naming the fix when `path` cannot be (or become) a directory this process writes in (`given`: what
    the user typed, when `path` is derived from it, e.g. a file's folder)."""
    given = path if given is None else given
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {given}: {path} is a file, not a directory; choose another {flag}")
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{flag} {given}: {existing} is a file, so no directory can be made under it; "
                         f"choose another {flag}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {given}: {existing} is not writable; choose another {flag}")


def make_dir(path: Path, flag: str = "--out") -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a read-only file system, a quota: what os.access cannot foresee
        raise UsageError(f"{flag} {path}: cannot create it ({exc.strerror or exc}); choose another {flag}") from None


def prepare_run_dir(out: Path, resume: bool, manifest: dict[str, Any] | None) -> list[EpisodeRecord]:
    """Check a run directory can be created, or reopen it; returns the records already there (resume, which needs
    the new run's `manifest` to compare protocols)."""
    check_writable_dir(out)
    manifest_path = out / "manifest.json"
    if out.exists() and any(out.iterdir()):
        if not resume:
            raise UsageError(
                f"run directory {out} is not empty: resume it with --resume {out}, or choose another --out"
            )
        if not manifest_path.exists():
            raise UsageError(f"{out} has no manifest.json, so it cannot be resumed; choose another --out")
        assert manifest is not None, "a resumed run's protocol is compared with its manifest"
        try:
            old = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as exc:
            raise UsageError(f"{manifest_path} is not valid JSON ({exc.msg}); choose another --out") from None
        diffs = protocol_differences(old.get("protocol", {}), manifest["protocol"])
        if diffs:
            raise UsageError(f"cannot resume {out}: the protocol differs from its manifest ({'; '.join(diffs)})")
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                existing = read_records(out / "records.jsonl")
            for w in caught:
                print(f"warning: {w.message}", file=sys.stderr)
        except RecordError as exc:
            raise UsageError(f"cannot resume: {exc}") from None
        return existing
    if resume and not out.exists():
        raise UsageError(f"--resume {out}: no such run directory")
    return []


def note_resumption(manifest_path: Path, current: dict[str, Any], episodes: int) -> None:
    """Append to the manifest which code ran the episodes a resume adds: the protocol matched, but the commit may
    differ (a guard re-measured against reused unguarded records runs all of its arm this way)."""
    try:
        doc = json.loads(manifest_path.read_text())
    except (OSError, json.JSONDecodeError):
        return  # prepare_run_dir has read it; a file gone meanwhile loses only this note
    note = {
        "at": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), "git": current.get("git"),
        "command": current.get("command"), "episodes": episodes,
    }
    # The guard that runs the added episodes describes the run (its privileged flag, its files' digests): a guarded
    # arm re-measured against reused unguarded records (scripts/guard_reuse_unguarded.py) starts from the manifest
    # of a run with other guard options, whose description would otherwise stay.
    if "guard" in current and doc.get("guard") != current["guard"]:
        note["guard_before"] = doc.get("guard")
        doc["guard"] = current["guard"]
    doc.setdefault("resumptions", []).append(note)
    write_json_atomic(manifest_path, doc)


def load_resume_config(run_dir: Path) -> tuple[RunConfig, list[str]]:
    """The config a run was started with, from its manifest (for `run --resume DIR` with nothing else)."""
    path = run_dir / "manifest.json"
    if not path.exists():
        raise UsageError(f"--resume {run_dir}: no manifest.json there")
    data = json.loads(path.read_text())
    try:
        config = config_from_manifest(data)
    except (ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"--resume {run_dir}: manifest.json has an unreadable config or stress condition "
                         f"({exc})") from None
    return config, data.get("command", [])[1:]


def config_from_manifest(manifest: dict[str, Any]) -> RunConfig:
    """The `RunConfig` a manifest records (ValueError, KeyError or TypeError for one that does not hold a config)."""
    from harness.pipeline.config import StressCondition

    cfg = dict(manifest["config"])
    conditions = StressCondition.all_from_config(cfg)
    cfg.pop("conditions", None)
    cfg.pop("conditions_full", None)  # manifests written before conditions serialised themselves
    cfg.pop("served_at", None)  # a finished run's server addresses mean nothing to its resumption
    for key in ("tasks", "inits", "plugins"):
        cfg[key] = tuple(cfg[key])
    for key in ("backbone_opts", "guard_opts"):
        cfg[key] = tuple(tuple(x) for x in cfg[key])
    return RunConfig(**cfg, conditions=conditions)


@dataclasses.dataclass
class OpenRun:
    """A run whose directory, manifest and workers are in place: what is left is its pending episodes."""

    config: RunConfig  # with the shared model's addresses, when the run serves one
    run_id: str
    run_dir: Path
    manifest: dict[str, Any]
    reach: dict[str, dict[str, Any]]
    todo: list
    executor: Any
    shared: SharedModel | None


def execute(
    argv: list[str],
    config: RunConfig,
    registry: Registry,
    out: Path | None,
    resume: bool,
    progress: bool = True,
) -> int:
    """Run `config` into `out` (default `results/<run-id>`): open the run, run its pending episodes as records,
    write the summary. Returns the exit code (0, 1 when the run could not continue, 130 when interrupted)."""
    resolved = resolve(config, registry)
    check_backbone(resolved)
    suite = resolved.suite_entry.cls()
    run_dir = out if out is not None else RESULTS_ROOT / default_run_id(config)
    ensure_gl()  # before any worker starts: they inherit the backend
    run = open_run(argv, resolved, registry, run_dir, resume)
    announce(run, resolved, suite)
    outcome = run_episodes(run, progress)
    if outcome == INTERRUPTED:
        return 130
    summary = close_run(run)
    if outcome:
        print(f"error: the run could not continue: {outcome.splitlines()[0]}", file=sys.stderr)
        return 1
    print_summary(summary, run.run_dir)
    return 0


def open_run(argv: list[str], resolved: Resolved, registry: Registry, run_dir: Path, resume: bool) -> OpenRun:
    """The run directory checked, the manifest written, the workers started. A new run's workers start first (its
    directory's checks need no manifest and its config is final), so they load and build their first envs while
    the manifest is made; a resumed run's need the records already there, a shared model's its servers' addresses."""
    config = resolved.config
    run_id = run_dir.name
    early = not resume and not uses_shared_model(config)
    executor = None
    if early:
        existing = prepare_run_dir(run_dir, resume, None)
        # What the backbone must fix for this suite (OFT: its statistics key) is refused here, in one line, before
        # any worker loads a model and prints its own loading lines over it.
        resolved.backbone_entry.cls.suite_facts(resolved.backbone_params, resolved.suite_entry.cls.name)
        executor = start_workers(config, run_id, run_dir, plan(config))
    try:
        manifest = build_manifest(argv, run_id, config, resolved, registry)
        reach = condition_reach(resolved)
        manifest["reach"] = reach
        if not early:
            existing = prepare_run_dir(run_dir, resume, manifest)
        shared = None
        if uses_shared_model(config) and pending(config, existing):
            shared = start_shared_model(config, gpu_count(config, registry))
            manifest["backbone"]["shared_model"] = shared.describe()
            config = dataclasses.replace(config, served_at=shared.addresses)
        if resume and existing:
            run_id = existing[0].run_id
            manifest["run_id"] = run_id
        make_dir(run_dir)
        if not (run_dir / "manifest.json").exists():
            write_json_atomic(run_dir / "manifest.json", manifest)
    except BaseException:
        if executor is not None:
            executor.close()  # they have written nothing
        raise
    todo = pending(config, existing)
    if resume and existing and todo:
        note_resumption(run_dir / "manifest.json", manifest, len(todo))
    if executor is None:
        executor = start_workers(config, run_id, run_dir, todo)
    return OpenRun(config, run_id, run_dir, manifest, reach, todo, executor, shared)


def start_workers(config: RunConfig, run_id: str, run_dir: Path, episodes: list) -> Any:
    """The run's executor, its workers loading and building their first envs while the rest of start-up runs."""
    executor = make_executor(config, run_id, str(run_dir))
    executor.start(episodes)
    return executor


def announce(run: OpenRun, resolved: Resolved, suite: Any) -> None:
    """What the run is about to do, and every warning, before episode one."""
    config = run.config
    total = len(plan(config))
    print(
        f"rcrm-harness: {suite.name} | backbone {config.backbone} | arms {', '.join(config.arms)} | "
        f"{len(config.conditions)} stress condition(s) | {total} episodes ({total - len(run.todo)} already done) "
        f"-> {run.run_dir}",
        file=sys.stderr,
    )
    for line in warning_lines(run.reach):
        print(line, file=sys.stderr)
    note = resolved.guard_entry.cls.calibration_note(config.calibration) if resolved.guard_entry else None
    if note:
        print(f"rcrm-harness: {note}", file=sys.stderr)
    warn_calibration_overlap(resolved, suite.name)


def run_episodes(run: OpenRun, progress: bool) -> object | str | None:
    """The pending episodes, each record written (fsynced) as it comes. Returns None when all ran, the reason when
    the run could not continue, or `INTERRUPTED` (Ctrl-C: the records so far stay, nothing is summarised)."""
    from harness.results.records import RecordWriter

    records_path = run.run_dir / "records.jsonl"
    bar = Progress(total=len(run.todo), enabled=progress, arms=run.config.arms)
    with RecordWriter(records_path) as writer, _stopping(run.shared):

        def on_record(record: EpisodeRecord) -> None:
            writer.write(record)
            bar.update(record)

        try:
            run.executor.run(run.todo, on_record)
        except RunAborted as exc:
            return str(exc)
        except KeyboardInterrupt:
            bar.close()
            print(f"\ninterrupted: {records_path} keeps every finished episode; resume with --resume {run.run_dir}",
                  file=sys.stderr)
            return INTERRUPTED
        finally:
            bar.close()
    return None


def close_run(run: OpenRun) -> dict[str, Any]:
    """The records rewritten in plan order, the summary written, the loaded backbone added to the manifest."""
    records = finalize_records(run.config, run.run_dir / "records.jsonl")
    summary = summarize(final_records(records), stress_conditions=run.config.conditions)
    summary["run_id"] = run.run_id
    summary["env_constructions"] = getattr(run.executor, "env_constructions", None)
    write_json_atomic(run.run_dir / "summary.json", summary)
    if run.executor.backbone_description:
        manifest_now = json.loads((run.run_dir / "manifest.json").read_text())
        manifest_now["backbone"]["loaded"] = run.executor.backbone_description
        write_json_atomic(run.run_dir / "manifest.json", manifest_now)
    return summary


@contextlib.contextmanager
def _stopping(shared: SharedModel | None) -> Iterator[None]:
    """The run's shared model servers end with the run, however it ends."""
    try:
        yield
    finally:
        if shared is not None:
            shared.stop()


def print_summary(summary: dict[str, Any], run_dir: Path) -> None:
    for stress_id, entry in summary["conditions"].items():
        parts = []
        for arm, c in entry["arms"].items():
            parts.append(f"{arm} {c['successes']}/{c['episodes']}" + (f" ({c['errors']} errors)" if c["errors"] else ""))
        reach = entry.get("reach", {}).get("status")
        marked = f" ({reach} this backbone)" if reach == DOES_NOT_REACH else ""
        line = f"stress {stress_id}{marked}: " + ", ".join(parts)
        if "paired" in entry and entry["paired"]["difference"] is not None:
            line += f", paired difference (guarded - unguarded) {100 * entry['paired']['difference']:+.1f} pp"
        print(line, file=sys.stderr)
    print(f"records: {run_dir / 'records.jsonl'}", file=sys.stderr)


def warn_calibration_overlap(resolved: Resolved, suite: str) -> int:
    """Before episode one: say how many of the run's scenes the guard's calibration was fitted on (their records
    carry `calibration_overlap: true`). Returns that number."""
    from harness.infra.init_source import init_key
    from harness.pipeline.worker import calibration_episodes

    fitted = calibration_episodes(resolved)
    config = resolved.config
    overlap = [(t, i) for t in config.tasks for i in config.inits
               if init_key(suite, t, config.init_source, i, config.init_seed) in fitted]
    if overlap:
        t, i = overlap[0]
        print(f"warning: {len(overlap)} of this run's {len(config.tasks) * len(config.inits)} scenes are episodes the "
              f"guard's calibration was fitted on (first: task {t}, init {i}); their pairs evaluate on calibration "
              f"data and are marked calibration_overlap in the records. Calibrate on fresh placements "
              f"(`rcrm-harness calibrate --init fresh:10`) or evaluate on other init states.", file=sys.stderr)
    return len(overlap)
