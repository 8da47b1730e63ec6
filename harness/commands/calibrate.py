"""`rcrm-harness calibrate`: run clean episodes and write RCRM-Guard's calibration file.

    rcrm-harness calibrate --suite spatial --backbone scripted --init fresh:10 --out results/calib-spatial.json

This is an ordinary `rcrm-harness run` (same runner, workers, records, manifest, resume) of the clean condition
with the guard in its `record` variant, which scores every chunk and changes nothing; the guarded arm's reports
hold the guard's inputs on every query, which become the calibration file. The unguarded arm runs beside it as an
A/A check: a recording guard must leave every episode exactly as it was, and calibration refuses a run where it
did not. The default calibrates on fresh seeded placements (`--init fresh:10`: ten per task, sampled from the BDDL
regions as LIBERO's reset does), which the official evaluation never uses, so every official init state stays an
evaluation episode; `--init 40-49` calibrates on official states instead, and a run evaluating on those is warned
and its pairs marked.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

from harness.commands.options import add_guard_options, add_output_options, add_run_options, out_to_resume, run_values
from harness.errors import UsageError

DEFAULT_INITS = "fresh:10"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="write the default guard's calibration file from clean episodes",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_options(p, init_default=DEFAULT_INITS, stress=False, guard=False)
    add_guard_options(p, default=None, help="the guard to calibrate (default: the default guard, RCRM-Guard among the "
                      "built-ins; any guard that declares recording_opts); --guard-opt sets its options beside them")
    add_output_options(p, "calibration file (default: results/calibration-<suite>-<backbone>.json)")
    p.set_defaults(handler=main)


def recording_guard(args: argparse.Namespace, registry) -> type:
    """The guard class to calibrate; one that cannot record is refused with the fix."""
    from harness.pipeline.config import default_guard

    name = args.guard or default_guard(registry, "calibrate")
    cls = registry.get("guard", name).cls
    if cls.recording_opts is None:
        raise UsageError(f"--guard {name}: this guard has nothing to calibrate (it declares no recording_opts); "
                         "choose a guard that uses a calibration, e.g. the default one (drop --guard)")
    return cls


def recording_values(args: argparse.Namespace, guard: type):
    """The underlying run: the clean condition, the guard with its recording options and the user's."""
    fixed = dict(guard.recording_opts)
    for opt in args.guard_opt:
        key = opt.split("=", 1)[0].strip()
        if key in fixed:
            raise UsageError(f"--guard-opt {key}: calibration always records with {key}={fixed[key]}; drop it")
    recording = tuple(f"{key}={value}" for key, value in guard.recording_opts)
    return run_values(args).but(stress="none", severity=None, stress_opts=(), guard=guard.name,
                                guard_opts=recording + tuple(args.guard_opt))


def main(args: argparse.Namespace) -> int:
    from harness.results.records import read_records, write_text_atomic
    from harness.pipeline.plan import final_records

    if not args.suite:
        raise UsageError("--suite is required (e.g. --suite spatial)")
    from harness.api.session import check_writable_dir

    out = Path(out_to_resume(args) or f"results/calibration-{args.suite}-{args.backbone}.json")
    if out.suffix != ".json":
        raise UsageError(f"--out {out}: the calibration file must end in .json")
    if out.is_dir():
        raise UsageError(f"--out {out}: that is a directory; name the calibration file, e.g. {out / 'calibration.json'}")
    check_writable_dir(out.parent, "--out", given=out)
    run_dir = Path(args.run_dir) if args.run_dir else out.with_suffix(".run")
    if out.exists() and not args.resume:
        raise UsageError(f"--out {out} exists: remove it, choose another --out, or add --resume")
    from harness.api.build import build_run, plugin_registry
    from harness.api.session import execute

    registry = plugin_registry(args.plugin)
    guard = recording_guard(args, registry)
    config, registry = build_run(recording_values(args, guard), registry)
    code = execute(getattr(args, "argv", ["calibrate"]), config, registry, run_dir,
                   resume=bool(args.resume and run_dir.exists()),
                   progress=not args.no_progress)
    if code != 0:
        return code
    records = final_records(read_records(run_dir / "records.jsonl"))
    guarded = sorted((r for r in records if r.arm == "guarded"), key=lambda r: (r.task_id, r.init_index))
    unguarded = {(r.task_id, r.init_index): r for r in records if r.arm == "unguarded"}
    differ = [(r.task_id, r.init_index) for r in guarded
              if (r.task_id, r.init_index) in unguarded and r.actions_digest != unguarded[(r.task_id, r.init_index)].actions_digest]
    if differ:
        print(f"error: the recording guard changed the executed actions of {len(differ)} episode(s) "
              f"(first: task {differ[0][0]}, init {differ[0][1]}); this is a bug, no calibration written",
              file=sys.stderr)
        return 1
    meta = {
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "suite": config.suite,
        "backbone": config.backbone,
        "backbone_opts": dict(config.backbone_opts),
        "tasks": list(config.tasks),
        "inits": list(config.inits),
        "init_source": config.init_source,
        "init_seed": config.init_seed,
        "seed": config.seed,
        "max_steps": config.max_steps,
        "run_dir": str(run_dir),
        "guard_version": guard.version,
        "command": ["rcrm-harness", *getattr(args, "argv", [])],
    }
    doc = guard.calibration_document(guarded, meta)
    if not doc["episodes"]:
        print("error: no clean episode produced calibration rows (see the run's records for errors)", file=sys.stderr)
        return 1
    out.parent.mkdir(parents=True, exist_ok=True)
    # Compact: the rows are tens of thousands of numbers.
    write_text_atomic(out, json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n")
    s = doc["stats"]
    print(f"calibration: {s['episodes']} clean episodes ({s['successes']} successes), {s['chunks']} chunks, "
          f"{len(doc['skipped'])} skipped -> {out}", file=sys.stderr)
    return 0
