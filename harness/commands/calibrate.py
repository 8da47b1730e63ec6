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

from harness.commands.collection import add_collection_options, execute_run, forwarded_run_argv, out_to_resume
from harness.config import DEFAULT_GUARD
from harness.errors import UsageError

DEFAULT_INITS = "fresh:10"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="write RCRM-Guard's calibration file from clean episodes",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", required=False, help="suite name or alias, required (e.g. spatial)")
    p.add_argument("--backbone", default="scripted", help="backbone name (default: scripted)")
    p.add_argument("--backbone-opt", action="append", default=[], metavar="KEY=VALUE", help="backbone option")
    p.add_argument("--tasks", help="task indices, e.g. 0,3,5-9 (default: all)")
    p.add_argument("--init", default=DEFAULT_INITS,
                   help=f"fresh:N[@SEED] fresh placements, or official init-state indices (default {DEFAULT_INITS})")
    p.add_argument("--guard", default=DEFAULT_GUARD,
                   help=f"the guard to calibrate (default: {DEFAULT_GUARD}; any guard that declares recording_opts)")
    p.add_argument("--guard-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="guard options of the recording guard (e.g. gripper_dwell=8)")
    p.add_argument("--out", help="calibration file (default: results/calibration-<suite>-<backbone>.json)")
    add_collection_options(p)
    p.set_defaults(handler=main)


def recording_guard(args: argparse.Namespace) -> type:
    """The guard class to calibrate; one that cannot record is refused with the fix."""
    from harness.registry import build_registry

    cls = build_registry(tuple(args.plugin)).get("guard", args.guard).cls
    if cls.recording_opts is None:
        raise UsageError(f"--guard {args.guard}: this guard has nothing to calibrate (it declares no recording_opts); "
                         f"choose a guard that uses a calibration, e.g. --guard {DEFAULT_GUARD}")
    return cls


def _run_argv(args: argparse.Namespace, run_dir: Path, guard: type) -> list[str]:
    recording = [x for key, value in guard.recording_opts for x in ("--guard-opt", f"{key}={value}")]
    argv = ["run", "--suite", args.suite, "--backbone", args.backbone, "--init", args.init, "--stress", "none",
            "--guard", guard.name, *recording, "--out", str(run_dir), *forwarded_run_argv(args)]
    if args.tasks:
        argv += ["--tasks", args.tasks]
    for opt in args.backbone_opt:
        argv += ["--backbone-opt", opt]
    fixed = dict(guard.recording_opts)
    for opt in args.guard_opt:
        key = opt.split("=", 1)[0].strip()
        if key in fixed:
            raise UsageError(f"--guard-opt {key}: calibration always records with {key}={fixed[key]}; drop it")
        argv += ["--guard-opt", opt]
    return argv


def main(args: argparse.Namespace) -> int:
    from harness.records import read_records, write_text_atomic
    from harness.plan import final_records

    if not args.suite:
        raise UsageError("--suite is required (e.g. --suite spatial)")
    from harness.session import check_writable_dir

    out = Path(out_to_resume(args) or f"results/calibration-{args.suite}-{args.backbone}.json")
    if out.suffix != ".json":
        raise UsageError(f"--out {out}: the calibration file must end in .json")
    if out.is_dir():
        raise UsageError(f"--out {out}: that is a directory; name the calibration file, e.g. {out / 'calibration.json'}")
    check_writable_dir(out.parent, "--out", given=out)
    run_dir = Path(args.run_dir) if args.run_dir else out.with_suffix(".run")
    if out.exists() and not args.resume:
        raise UsageError(f"--out {out} exists: remove it, choose another --out, or add --resume")
    guard = recording_guard(args)
    code, config, registry = execute_run(_run_argv(args, run_dir, guard), run_dir, resume=args.resume,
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
