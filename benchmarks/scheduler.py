"""Scheduler benchmark (not a test): what a second worker buys on a small run, and how soon the first episode starts.

One `rcrm-harness run` per row, timed from outside as a user would see it: the scripted expert, unguarded, on
LIBERO-Spatial tasks 0-1 x init states 0-7 (16 episodes at the official horizon), with 1 and with 2 workers. For
each run:

- total_s: the whole process, command to exit;
- first_start_s: command to the first episode's start (when the first record line is appended to records.jsonl,
  minus that record's own `wall_s`, its episode's reset-to-last-step time; polled every 50 ms);
- env_constructions: from summary.json (2 tasks: 2 at best);
- episode_s: the sum of the records' `wall_s` (the episodes themselves, however they were spread).

`--repo DIR` runs another checkout (e.g. an export of an earlier commit) with this same script, so two schedulers
can be compared on the same machine in one sitting. Rows run one after the other, never at the same time.

    python benchmarks/scheduler.py                         # this checkout
    python benchmarks/scheduler.py --repo /tmp/old-export  # another one
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
PLUGINS = "libero_suites,builtin_backbones,builtin_stressors,builtin_guards"


def timed_run(repo: Path, workers: int, tasks: str, inits: str) -> dict[str, Any]:
    out = Path(tempfile.mkdtemp(prefix="rcrm-sched-")) / "run"
    cmd = [sys.executable, "-c", "import sys; from harness.cli import main; sys.exit(main())", "run",
           "--suite", "spatial", "--tasks", tasks, "--init", inits, "--workers", str(workers), "--no-progress",
           "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(repo), RCRM_HARNESS_PLUGINS=PLUGINS)
    records = out / "records.jsonl"
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=str(repo), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    first = None
    while proc.poll() is None:
        if first is None and records.exists():
            text = records.read_text()
            if "\n" in text:  # the first finished episode's record, appended (fsynced) as it finished
                first = time.monotonic() - start - json.loads(text.split("\n", 1)[0])["wall_s"]
        time.sleep(0.05)
    total = time.monotonic() - start
    err = proc.stderr.read() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"run failed ({proc.returncode}): {err[-2000:]}")
    lines = [json.loads(x) for x in records.read_text().splitlines() if x.strip()]
    summary = json.loads((out / "summary.json").read_text())
    return {"workers": workers, "total_s": round(total, 1), "first_start_s": None if first is None else round(first, 2),
            "env_constructions": summary.get("env_constructions"), "episodes": len(lines),
            "episode_s": round(sum(r["wall_s"] for r in lines), 1),
            "successes": sum(r["success"] for r in lines)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repo", type=Path, default=REPO, help="checkout to run (default: this one)")
    p.add_argument("--tasks", default="0,1", help="task indices (default 0,1)")
    p.add_argument("--init", default="0-7", help="init states (default 0-7)")
    p.add_argument("--workers", default="1,2", help="worker counts, one run each, in this order (default 1,2)")
    args = p.parse_args()
    rows = [timed_run(args.repo.resolve(), int(w), args.tasks, args.init) for w in args.workers.split(",")]
    for row in rows:
        print(json.dumps(row))
    base = rows[0]
    for row in rows[1:]:
        print(f"{row['workers']} workers vs {base['workers']}: {base['total_s'] / row['total_s']:.2f}x sooner "
              f"(whole process)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
