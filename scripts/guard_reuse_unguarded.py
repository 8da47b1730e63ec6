"""Seed a run directory for a re-measured guard with the unguarded arm of an earlier run of the same command.

    python scripts/guard_reuse_unguarded.py SRC DST [--calibration PATH] [key=value ...]
    rcrm-harness run <SRC's args> [--calibration PATH] [--guard-opt key=value ...] --out DST --resume

The unguarded arm reads nothing of the guard (same seed, same stress realisations, same records: the harness is
deterministic), so re-measuring a changed guard needs only its guarded arm. DST gets SRC's unguarded records and
SRC's manifest with the protocol's guard options set to the given ones (the resume check compares the protocol),
and, with `--calibration`, the protocol's calibration path set to PATH (the same file read from another
checkout: its digest is in every guarded record), plus `reused_unguarded_from` naming SRC, so the run says what it reused. The guarded arm then runs in full, on the
code of the checkout that runs it (the manifest's `resumptions` names that commit).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, rest = Path(argv[0]), Path(argv[1]), argv[2:]
    calibration = None
    if rest[:1] == ["--calibration"]:
        calibration, rest = rest[1], rest[2:]
    opts = dict(kv.split("=", 1) for kv in rest)
    if dst.exists() and any(dst.iterdir()):
        print(f"{dst} is not empty", file=sys.stderr)
        return 2
    manifest = json.loads((src / "manifest.json").read_text())
    manifest["protocol"]["guard_opts"] = opts
    if calibration is not None:
        manifest["protocol"]["calibration"] = calibration
    manifest["reused_unguarded_from"] = str(src)
    lines = [line for line in (src / "records.jsonl").read_text().splitlines()
             if line.strip() and json.loads(line).get("arm") == "unguarded"]
    dst.mkdir(parents=True, exist_ok=True)
    (dst / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    (dst / "records.jsonl").write_text("".join(line + "\n" for line in lines))
    print(f"{dst}: {len(lines)} unguarded records from {src}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
