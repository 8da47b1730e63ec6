"""No prompts, no surprises: LIBERO config handling and the choice of a GL backend."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml

from harness.errors import UsageError
from harness.infra.gl import INSTALL_HINT, ensure_gl, probe
from harness.suites.libero_config import config_for, ensure_libero_config
from tests.conftest import run_cli


def test_pinned_distribution_needs_no_config(tmp_path, monkeypatch):
    monkeypatch.delenv("LIBERO_CONFIG_PATH", raising=False)
    assert ensure_libero_config(managed_dir=tmp_path / "managed") is None
    assert not (tmp_path / "managed").exists()


def test_a_prompting_distribution_gets_a_config_in_a_managed_folder(tmp_path, monkeypatch):
    # setenv first so that monkeypatch restores the variable's absence: the config written here points LIBERO
    # at an empty checkout, and leaking it would break every later test that builds an env.
    monkeypatch.setenv("LIBERO_CONFIG_PATH", "")
    monkeypatch.delenv("LIBERO_CONFIG_PATH")
    root = tmp_path / "checkout" / "libero" / "libero"
    (root / "bddl_files").mkdir(parents=True)
    written = ensure_libero_config(root=root, managed_dir=tmp_path / "managed")
    assert written == tmp_path / "managed" / "config.yaml"
    assert os.environ["LIBERO_CONFIG_PATH"] == str(tmp_path / "managed")
    data = yaml.safe_load(written.read_text())
    assert data == config_for(root)
    assert data["bddl_files"] == str(root / "bddl_files") and data["assets"] == str(root / "assets")


def test_importing_the_original_style_libero_does_not_prompt(tmp_path):
    """A stand-in for the original LIBERO package (its import-time `input()` when config.yaml is missing) is
    importable without a prompt once the harness has written the config, with stdin closed."""
    pkg = tmp_path / "site" / "libero" / "libero"
    pkg.mkdir(parents=True)
    (pkg.parent / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text(
        "import os\n"
        "cfg = os.path.join(os.environ.get('LIBERO_CONFIG_PATH', os.path.expanduser('~/.libero')), 'config.yaml')\n"
        "if not os.path.exists(cfg):\n"
        "    input('Do you want to specify a custom path for the dataset folder? (Y/N): ')\n"
    )
    code = (
        "import sys; sys.path.insert(0, %r)\n"
        "from harness.suites.libero_config import ensure_libero_config\n"
        "from pathlib import Path\n"
        "ensure_libero_config(root=Path(%r), managed_dir=Path(%r))\n"
        "import libero.libero\n"
        "print('imported')\n"
    ) % (str(tmp_path / "site"), str(pkg), str(tmp_path / "managed"))
    env = {k: v for k, v in os.environ.items() if k != "LIBERO_CONFIG_PATH"}
    env["HOME"] = str(tmp_path / "home")
    out = subprocess.run([sys.executable, "-c", code], env=env, stdin=subprocess.DEVNULL, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and "imported" in out.stdout, out.stderr


def test_egl_works_here_and_is_chosen():
    assert probe("egl")
    assert os.environ["MUJOCO_GL"] in ("egl", "osmesa")


def test_no_working_backend_names_the_debian_packages(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("RCRM_HARNESS_GL_OK", raising=False)
    with pytest.raises(UsageError) as exc:
        ensure_gl(candidates=("no-such-gl",))
    assert str(exc.value) == INSTALL_HINT
    assert "libegl1 libgl1-mesa-dri" in INSTALL_HINT and "libosmesa6" in INSTALL_HINT


def test_a_broken_user_choice_of_backend_exits_2_with_one_line(tmp_path):
    env = {"MUJOCO_GL": "no-such-gl", "PYOPENGL_PLATFORM": "no-such-gl", "RCRM_HARNESS_GL_OK": ""}
    proc = run_cli("--suite", "spatial", "--backbone", "zero", "--tasks", "0", "--episodes", "1", "--out",
                   str(tmp_path / "run"), env=env)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "MUJOCO_GL=no-such-gl does not work here" in lines[0] and "libegl1" in lines[0]
    assert not (tmp_path / "run").exists()
