"""Shared test setup.

Plugin autoload is pinned to our own entry points, so a developer's installed third-party plugins cannot change
results; a test that wants another plugin names it (`--plugin` or `RCRM_HARNESS_PLUGINS`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BUILTIN_PLUGINS = "libero_suites,builtin_backbones,builtin_stressors,builtin_guards"
os.environ["RCRM_HARNESS_PLUGINS"] = BUILTIN_PLUGINS

from harness.infra.gl import ensure_gl  # noqa: E402

ensure_gl()

REPO = Path(__file__).resolve().parent.parent


def run_cli(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None, timeout: float = 1200) -> subprocess.CompletedProcess:
    """Run `rcrm-harness ARGS` in a real subprocess, as a user would."""
    full_env = dict(os.environ)
    if env:
        full_env.update(env)
    return subprocess.run(
        [sys.executable, "-m", "harness.cli", *args],
        cwd=str(cwd or REPO),
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="session")
def spatial_suite():
    from harness.interfaces.registry import build_registry

    return build_registry().get("suite", "spatial").cls()
