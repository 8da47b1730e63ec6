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


def test_a_real_install_puts_one_top_level_package_into_site_packages(tmp_path):
    """`plugins/`, `stress/` and `suites/` install under the `harness` namespace (setup.py), the entry points name
    them there, and RCRM-Guard's shipped calibration comes along as package data."""
    import shutil

    source, target = tmp_path / "source", tmp_path / "site"  # a copy: the build writes build/ and egg-info into it
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(".git", ".venv*", "results", "build", "*.egg-info",
                                                                "__pycache__", "docs", "tests", "benchmarks"))
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                           "--quiet", "--target", str(target), str(source)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    packages = {p.name for p in target.iterdir() if p.is_dir() and not p.name.endswith(".dist-info")} - {"bin"}
    assert packages == {"harness"}, packages
    for folder in ("plugins", "stress", "suites"):
        assert (target / "harness" / folder / "__init__.py").exists()
    assert list((target / "harness" / "plugins" / "rcrm" / "calibrations").glob("*.json.gz"))
    (dist,) = target.glob("rcrm_harness-*.dist-info")
    groups = (dist / "entry_points.txt").read_text()
    named = [line.split("=", 1)[1].strip() for line in groups.splitlines() if " = " in line]
    assert named and all(value.startswith("harness.") for value in named), named
