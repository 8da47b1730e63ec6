"""The README's first command installs the core only (no extras): every built-in must still load there."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import REPO

BLOCK_EXTRAS = ("import sys\n"
                "for name in ('msgpack', 'websockets', 'torch', 'lerobot', 'ray', 'transformers'):\n"
                "    sys.modules[name] = None  # importing it now raises ImportError, as on a core install\n")


def test_the_built_in_backbones_load_without_any_extra():
    code = BLOCK_EXTRAS + (
        "from harness.interfaces.registry import build_registry\n"
        "r = build_registry()\n"
        "assert not [s.line() for s in r.broken()], [s.line() for s in r.broken()]\n"
        "print(r.get('backbone', 'scripted').name, r.get('backbone', 'openpi').cls.available())\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=str(REPO), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    name, _, why = proc.stdout.strip().partition(" ")
    assert name == "scripted" and "openpi" in why  # the served backbone says which extra to install
