#!/usr/bin/env python3
"""Average the weights of several saved checkpoints of one LeRobot training run into a new policy folder.

    python scripts/average_checkpoints.py RUN/train/checkpoints/002000 RUN/train/checkpoints/003000 \
        RUN/train/checkpoints/004000 --out RUN/train/averaged/002000-004000

Why: trained with a constant learning rate, behaviour cloning's closed-loop success swings between neighbouring
checkpoints (task 0: 11/20 at step 4000, 2/20 at 5000; docs/learned-policy.md), while the weights wander around a
region that fits the demonstrations. The mean of late checkpoints (stochastic weight averaging, applied after the
fact) sits nearer that region's middle. It is one more candidate for the recipe's checkpoint selection, judged on the
same validation placements as the others, never a number by itself.

Each argument is a checkpoint folder (holding `pretrained_model/`) or a `pretrained_model` folder. They must be
checkpoints of the same model: the same config, the same normalisation statistics, the same tensors (names, shapes,
dtypes); otherwise the script refuses in one line and writes nothing. The output is the first one's
`pretrained_model` folder with `model.safetensors` replaced by the element-wise mean, plus `averaged_from.json`
(each source's path, training step and digest), and loads with `--backbone lerobot --backbone-opt path=OUT`.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

WEIGHTS = "model.safetensors"
# What must be byte-identical between the sources: the input/output pipelines and their normalisation statistics.
SAME_FILES = ("policy_preprocessor.json", "policy_postprocessor.json")
# The policy's definition must agree as JSON, but for where a resumed training run loaded its weights from (lerobot
# writes `pretrained_path` into every checkpoint saved after a resume).
CONFIG = "config.json"
CONFIG_IGNORED = ("pretrained_path",)


def pretrained_folder(path: Path) -> Path:
    folder = path / "pretrained_model" if (path / "pretrained_model").is_dir() else path
    if not (folder / WEIGHTS).is_file():
        raise SystemExit(f"average_checkpoints: {path} holds no {WEIGHTS} (nor pretrained_model/{WEIGHTS})")
    return folder


def training_step(folder: Path) -> int | None:
    state = folder.parent / "training_state" / "training_step.json"
    try:
        return int(json.loads(state.read_text())["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def policy_config(folder: Path) -> dict:
    config = json.loads((folder / CONFIG).read_text())
    return {k: v for k, v in config.items() if k not in CONFIG_IGNORED}


def check_same_model(folders: list[Path]) -> None:
    first = folders[0]
    for other in folders[1:]:
        a, b = policy_config(first), policy_config(other)
        if a != b:  # JSON values compare as Python's: a resumed run's `0` equals the first run's `false`
            key = next(k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k))
            raise SystemExit(f"average_checkpoints: {first} and {other} differ in {CONFIG} ({key}: {a.get(key)!r} vs "
                             f"{b.get(key)!r}): not checkpoints of one model (average one training run's checkpoints)")
        for name in SAME_FILES + tuple(sorted(p.name for p in first.glob("policy_*processor*.safetensors"))):
            a, b = first / name, other / name
            if a.exists() != b.exists() or (a.exists() and a.read_bytes() != b.read_bytes()):
                raise SystemExit(f"average_checkpoints: {first} and {other} differ in {name}: not checkpoints of one "
                                 "model (average only the checkpoints of one training run)")


def average(folders: list[Path]) -> dict:
    import torch
    from safetensors.torch import load_file

    states = [load_file(str(f / WEIGHTS)) for f in folders]
    keys = set(states[0])
    for folder, state in zip(folders[1:], states[1:]):
        if set(state) != keys:
            missing = sorted(keys ^ set(state))
            raise SystemExit(f"average_checkpoints: {folder} has other tensors than {folders[0]} (first: {missing[0]})")
        for k in keys:
            if state[k].shape != states[0][k].shape or state[k].dtype != states[0][k].dtype:
                raise SystemExit(f"average_checkpoints: tensor {k} is {tuple(state[k].shape)} {state[k].dtype} in "
                                 f"{folder}, {tuple(states[0][k].shape)} {states[0][k].dtype} in {folders[0]}")
    out = {}
    for k in sorted(keys):
        if states[0][k].is_floating_point():  # accumulate in float64 so the order of the sources does not matter
            out[k] = (sum(s[k].to(torch.float64) for s in states) / len(states)).to(states[0][k].dtype).contiguous()
        else:  # counters and indices: a mean means nothing; they are equal in one run's checkpoints or refused
            if any(not torch.equal(s[k], states[0][k]) for s in states[1:]):
                raise SystemExit(f"average_checkpoints: integer tensor {k} differs between the sources")
            out[k] = states[0][k]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+", type=Path, metavar="CHECKPOINT")
    ap.add_argument("--out", type=Path, required=True, help="new policy folder (must not exist)")
    args = ap.parse_args(argv)
    if len(args.checkpoints) < 2:
        raise SystemExit("average_checkpoints: name at least two checkpoints")
    folders = [pretrained_folder(p) for p in args.checkpoints]
    if len({f.resolve() for f in folders}) < len(folders):
        raise SystemExit("average_checkpoints: a checkpoint is named twice")
    if args.out.exists():
        raise SystemExit(f"average_checkpoints: {args.out} exists; name a new folder")
    check_same_model(folders)
    state = average(folders)

    from safetensors.torch import save_file

    from harness.infra.checkpoint import folder_digest

    tmp = args.out.with_name(args.out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(folders[0], tmp, ignore=shutil.ignore_patterns(WEIGHTS))
    save_file(state, str(tmp / WEIGHTS), metadata={"format": "pt"})
    sources = [{"path": str(f.resolve()), "step": training_step(f), "digest": folder_digest(f)} for f in folders]
    (tmp / "averaged_from.json").write_text(json.dumps({"mean_of": sources}, indent=2) + "\n")
    tmp.rename(args.out)  # whole or not at all: a stopped run leaves only the .partial folder
    steps = ", ".join(str(s["step"]) for s in sources)
    print(f"average_checkpoints: {args.out} = mean of {len(folders)} checkpoints (steps {steps})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
