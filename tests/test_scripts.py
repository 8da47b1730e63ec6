"""The measurement scripts in scripts/ speak the harness's rule for bad input: one line naming it, nothing half-done."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def test_stress_table_refuses_a_path_that_is_not_a_run_before_printing_anything(tmp_path: Path) -> None:
    # The learned-policy recipe hands it "$OUT"/s3/*, which stays literal when no stress stage ran.
    missing = tmp_path / "s3" / "*"
    done = subprocess.run([sys.executable, str(SCRIPTS / "stress_table.py"), str(missing)],
                          capture_output=True, text=True, cwd=SCRIPTS, timeout=120)
    assert done.returncode == 2
    assert done.stdout == ""  # no table header ahead of the refusal
    assert done.stderr.strip().splitlines() == [f"stress_table: {missing} is not a run directory (no manifest.json)"]
