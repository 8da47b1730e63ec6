"""Are two runs' results the same, byte for byte, once what measures time is left out?

    python scripts/same_results.py OLD NEW        # two run directories, two calibration .json files, or two
                                                  # `rest --out` folders
    python scripts/same_results.py --ignore ran OLD NEW    # also leave out every key named `ran` (a field one
                                                           # side's code does not write yet)

Run directories: every line of records.jsonl and summary.json; calibration files: the whole JSON but its three
provenance keys (`created`, `run_dir`, `command`: when and where it was made); `rest` folders: each round's run
directory as above, each round's model card (but its `command`), every array of its models (dtype, shape and a
digest of the bytes), and rest.json with each round's `models` folder reduced to its name. Left out everywhere: keys with a unit of
time among their words (`wall_s`, `wall_s_mean`, `round_trip_ms`: wall clock), and nothing else, so the two runs must have the same `--out` basename (the run id
is in every record). Prints `identical` and exits 0, or the first difference and exits 1.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


PROVENANCE = ("created", "run_dir", "command")
IGNORED: set[str] = set()  # --ignore KEY (repeatable)


def is_timing(key: str) -> bool:
    """`wall_s`, `wall_s_mean`, `backbone_s`, `round_trip_ms`, `load_seconds`: a unit of time among its words."""
    return bool({"s", "ms", "seconds"} & set(key.split("_")))


def untimed(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if not is_timing(k) and k not in IGNORED}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    return value


def model_lines(folder: Path) -> list[dict[str, Any]]:
    import hashlib

    import numpy as np

    lines: list[dict[str, Any]] = []
    card = folder / "model_card.json"
    if card.exists():
        lines.append({k: v for k, v in json.loads(card.read_text()).items() if k not in PROVENANCE})
    for npz in sorted(folder.glob("*.npz")):
        with np.load(npz) as arrays:
            lines.append({"file": npz.name, "arrays": {k: [str(arrays[k].dtype), list(arrays[k].shape),
                                                           hashlib.sha256(arrays[k].tobytes()).hexdigest()]
                                                       for k in sorted(arrays.files)}})
    return lines


def canonical(path: Path) -> list[str]:
    if path.is_dir() and (path / "rest.json").exists():
        document = json.loads((path / "rest.json").read_text())
        for r in document.get("rounds", []):
            r["models"] = Path(r["models"]).name
        out = [json.dumps(untimed(document), sort_keys=True)]
        for run in sorted(path.glob("round-*.run")):
            out += canonical(run)
            out += [json.dumps(untimed(x), sort_keys=True) for x in model_lines(run.with_suffix(""))]
        return out
    if path.is_dir():
        lines = [json.loads(x) for x in (path / "records.jsonl").read_text().splitlines() if x.strip()]
        lines.append(json.loads((path / "summary.json").read_text()))
    else:
        document = json.loads(path.read_text())
        lines = [{k: v for k, v in document.items() if k not in PROVENANCE}]
    return [json.dumps(untimed(x), sort_keys=True) for x in lines]


def first_difference(a: Any, b: Any, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                return first_difference(a.get(key), b.get(key), f"{where}.{key}")
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                return first_difference(x, y, f"{where}[{i}]")
    return f"{where or '(top)'}: {json.dumps(a)[:200]} != {json.dumps(b)[:200]}"


def main(argv: list[str]) -> int:
    while argv[:1] == ["--ignore"] and len(argv) > 2:
        IGNORED.add(argv[1])
        argv = argv[2:]
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    old, new = (canonical(Path(p)) for p in argv)
    if len(old) != len(new):
        print(f"different: {len(old)} lines against {len(new)}")
        return 1
    for i, (a, b) in enumerate(zip(old, new)):
        if a != b:
            print(f"different at line {i + 1}: {first_difference(json.loads(a), json.loads(b))}")
            return 1
    print(f"identical ({len(old)} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
