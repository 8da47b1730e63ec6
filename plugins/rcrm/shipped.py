"""Calibrations that ship with rcrm-harness, so that `--guard on` on the embedded default backbone is the calibrated
guard out of the box.

One file per (backbone, suite), made by `rcrm-harness calibrate` with the backbone's default options on its default
fresh placements (`--init fresh:10`: ten seeded placements per task, none of them an official init state), so any
official init state is an evaluation episode:

    rcrm-harness calibrate --suite spatial --backbone scripted --init fresh:10 --out scripted-libero_spatial.json
    gzip -9 -n scripted-libero_spatial.json It is used only when the run gives no `--calibration`, runs that backbone with default
options on that suite, and names the `rcrm` guard; `--calibration none` runs the uncalibrated (rule-only) guard.
"""

from __future__ import annotations

from pathlib import Path

SHIPPED_DIR = Path(__file__).parent / "calibrations"


def shipped_calibration(backbone: str, suite: str, backbone_opts: tuple) -> Path | None:
    if backbone_opts:
        return None  # calibrated with default options only: a chunk-size change, say, changes what is typical
    path = SHIPPED_DIR / f"{backbone}-{suite}.json.gz"
    return path if path.is_file() else None

