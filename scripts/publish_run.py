"""Publish a finished run into results/published/NAME: its manifest.json and summary.json, its records compressed
(records.jsonl.gz) when they are small enough to commit, and COMMAND, the command that reproduces it from the
repository root.

    .venv/bin/python scripts/publish_run.py RUN_DIR NAME [--published results/published] [--max-mb 2]

The records are compressed as they are; when that exceeds --max-mb, the guard's per-chunk decision logs
(`guard_report.decisions`, what `rcrm-harness audit` reads) are dropped from them and they are compressed again;
when even that is too large, only the summary and manifest are published and PUBLISHED.json says so. Before anything
is written, the statistics recomputed from the records to be published must equal the run's summary.json: a trimmed
record may lose a log, never a number. NAME must be the run directory's name, because the run id (in every record)
is that name and COMMAND's `--out runs/NAME` has to reproduce it.
"""

from __future__ import annotations

import argparse
import gzip
import json
import shutil
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness.results.records import write_json_atomic  # noqa: E402
from harness.report.data import RunDirError, load_run  # noqa: E402

DEFAULT_MAX_MB = 2.0
DEFAULT_PUBLISHED = ROOT / "results" / "published"
# What the records determine (the run adds its id and how many environments it built).
STATISTICS_KEYS = ("conditions", "sweeps", "stats")


def fail(message: str) -> None:
    print(f"publish_run: {message}", file=sys.stderr)
    raise SystemExit(2)


def reproduction(manifest: dict[str, Any], name: str) -> str:
    """COMMAND's text: the run's own command, or, for a guarded arm re-measured on reused unguarded records
    (scripts/guard_reuse_unguarded.py), the three steps that rebuild it: the run it reused, the seeding, and the
    resumption that ran the guarded arm."""
    source = manifest.get("reused_unguarded_from")
    if not source:
        return command_line(manifest.get("command"), name)
    resumed = [r for r in manifest.get("resumptions") or [] if r.get("command")]
    if not resumed:
        fail("the run reused unguarded records but its manifest names no resumption that ran the guarded arm")
    source_name = Path(str(source)).name
    opts = " ".join(_quote(f"{k}={v}") for k, v in (manifest["protocol"].get("guard_opts") or {}).items())
    return "\n".join([
        "# 1. the run whose unguarded arm this one reuses (its own command)",
        command_line(manifest.get("command"), source_name),
        "# 2. its unguarded records seed this run",
        f".venv/bin/python scripts/guard_reuse_unguarded.py runs/{source_name} runs/{name} {opts}",
        "# 3. the guarded arm, run by resuming",
        command_line(resumed[-1]["command"], name),
    ])


def command_line(argv: list[str] | None, name: str) -> str:
    """A run's argv with its --out pointed at runs/NAME (same basename, so the same run id)."""
    argv = list(argv or [])
    if not argv:
        fail("the manifest holds no command")
    out: list[str] = [".venv/bin/rcrm-harness"]
    rest = iter(argv[1:])
    for arg in rest:
        if arg == "--out":
            next(rest, None)
            continue
        if arg.startswith("--out="):
            continue
        out.append(arg)
    out += ["--out", f"runs/{name}"]
    return " ".join(_quote(a) for a in out)


def _quote(arg: str) -> str:
    import shlex

    return shlex.quote(arg)


def trimmed(line: str) -> str:
    record = json.loads(line)
    report = record.get("guard_report")
    if isinstance(report, dict) and "decisions" in report:
        report["decisions"] = None
    return json.dumps(record, sort_keys=True, separators=(",", ":"))


def compress(lines: list[str]) -> bytes:
    # mtime 0: the same records give the same bytes, so republishing an unchanged run changes nothing in git
    return gzip.compress(("\n".join(lines) + "\n").encode("utf-8"), compresslevel=9, mtime=0)


def comparable(summary: dict[str, Any]) -> Any:
    """The statistics of a summary as JSON gives them back (tuples become lists), without what the run adds."""
    return json.loads(json.dumps({k: v for k, v in summary.items() if k in STATISTICS_KEYS}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, metavar="RUN_DIR")
    ap.add_argument("name", metavar="NAME")
    ap.add_argument("--published", type=Path, default=DEFAULT_PUBLISHED, help="default: results/published")
    ap.add_argument("--max-mb", type=float, default=DEFAULT_MAX_MB,
                    help=f"largest compressed records to commit, in MB (default {DEFAULT_MAX_MB})")
    args = ap.parse_args()
    run_dir: Path = args.run
    if args.name != run_dir.name:
        fail(f"NAME {args.name!r} differs from the run directory's name {run_dir.name!r}: the records' run id is "
             f"the directory name; rerun with --out runs/{args.name} or publish it as {run_dir.name}")
    try:
        run = load_run(run_dir)
    except RunDirError as exc:
        fail(str(exc))
    note = run.unfinished_note(str(run_dir))
    if note:
        fail(f"{note}; publish a finished run")
    summary_path = run_dir / "summary.json"
    if not summary_path.exists():
        fail(f"{run_dir} has no summary.json (the run did not finish)")
    written = json.loads(summary_path.read_text())
    if comparable(run.summary) != comparable(written):
        fail(f"{summary_path} differs from the statistics its records give with this harness; rerun the run, or "
             "publish it with the harness that wrote it")

    raw_lines = [line for line in (run_dir / "records.jsonl").read_text().splitlines() if line.strip()]
    limit = int(args.max_mb * 1_000_000)
    packed, how = compress(raw_lines), "records.jsonl.gz: every record as written"
    if len(packed) > limit:
        packed, how = compress([trimmed(line) for line in raw_lines]), \
            "records.jsonl.gz: every record, the guard's decision logs dropped (guard_report.decisions = null)"
    if len(packed) > limit:
        packed, how = b"", (f"no records: compressed they exceed {args.max_mb} MB; the summary and manifest are "
                            "the published result")

    dest: Path = args.published / args.name
    staging = dest.with_name(f".{args.name}.partial")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    shutil.copyfile(run_dir / "manifest.json", staging / "manifest.json")
    shutil.copyfile(summary_path, staging / "summary.json")
    if packed:
        (staging / "records.jsonl.gz").write_bytes(packed)
        try:  # what a reader of the published folder will load must give the run's own statistics
            again = load_run(staging)
        except RunDirError as exc:
            shutil.rmtree(staging)
            fail(f"the compressed records do not read back ({exc})")
        if comparable(again.summary) != comparable(written):
            shutil.rmtree(staging)
            fail("the trimmed records give other statistics than summary.json; publish with a larger --max-mb")
    (staging / "COMMAND").write_text(reproduction(run.manifest, args.name) + "\n")
    write_json_atomic(staging / "PUBLISHED.json", {"name": args.name, "records": how,
                                                  "records_bytes": len(packed), "episodes": len(run.records)})
    shutil.rmtree(dest, ignore_errors=True)
    staging.rename(dest)
    for path in dest.iterdir():
        path.chmod(0o644)
    print(f"publish_run: {dest} ({how}; {len(packed) / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
