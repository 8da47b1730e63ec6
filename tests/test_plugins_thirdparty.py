"""A third-party stressor package, exactly as the README shows it, installed into a temporary folder and run through
the real CLI; and broken plugins that must not take the others down."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.conftest import BUILTIN_PLUGINS, REPO, run_cli

README = REPO / "README.md"

BROKEN_PYPROJECT = textwrap.dedent(
    """
    [build-system]
    requires = ["setuptools>=61"]
    build-backend = "setuptools.build_meta"

    [project]
    name = "rcrm-broken-plugins"
    version = "0.0.7"

    [project.entry-points.rcrm_harness]
    broken_import = "rcrm_broken.bad_import"
    broken_class = "rcrm_broken.bad_class"

    [tool.setuptools]
    packages = ["rcrm_broken"]
    """
)
BAD_IMPORT = "import not_a_real_dependency  # noqa: F401\n"
BAD_CLASS = textwrap.dedent(
    """
    import numpy as np

    from harness.interfaces.hookspecs import hookimpl
    from harness.stress.base import ActionStressor


    class HalfTable(ActionStressor):
        name = "half-table"
        version = "1.0"
        severities = {0: {}, 1: {}, 2: {}, 3: {}, 4: {}}  # level 5 is missing

        def action(self, chunk, rng, query):
            return np.array(chunk)


    @hookimpl
    def register_stressors(register):
        register(HalfTable)
    """
)


def readme_files() -> dict[str, str]:
    """The files of the README's example package: fenced blocks tagged `file=PATH`."""
    blocks = re.findall(r"```\w+ file=(\S+)\n(.*?)```", README.read_text(), flags=re.S)
    return {path: body for path, body in blocks}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("thirdparty")
    packages = []
    gust = root / "rcrm-gust"
    files = readme_files()
    assert set(files) == {"pyproject.toml", "rcrm_gust/__init__.py"}
    for path, body in files.items():
        (gust / path).parent.mkdir(parents=True, exist_ok=True)
        (gust / path).write_text(body)
    packages.append(gust)
    broken = root / "rcrm-broken"
    (broken / "rcrm_broken").mkdir(parents=True)
    (broken / "pyproject.toml").write_text(BROKEN_PYPROJECT)
    (broken / "rcrm_broken" / "__init__.py").write_text("")
    (broken / "rcrm_broken" / "bad_import.py").write_text(BAD_IMPORT)
    (broken / "rcrm_broken" / "bad_class.py").write_text(BAD_CLASS)
    packages.append(broken)
    target = root / "site"
    res = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "--quiet",
         "--target", str(target), *map(str, packages)],
        capture_output=True, text=True, timeout=600,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert (target / "rcrm_gust" / "__init__.py").exists()
    return target


def env_for(site: Path, *plugins: str) -> dict[str, str]:
    return {"PYTHONPATH": str(site), "RCRM_HARNESS_PLUGINS": ",".join([BUILTIN_PLUGINS, *plugins])}


ALL = ("gust", "broken_import", "broken_class")


def test_list_shows_the_package_with_its_distribution_and_the_broken_ones_in_one_line(site):
    res = run_cli("list", "--params", env=env_for(site, *ALL))
    assert res.returncode == 0, res.stderr
    rows = res.stdout.splitlines()
    gust = next(r for r in rows if r.strip().startswith("gust "))
    assert gust.split()[:4] == ["gust", "0.3.1", "rcrm-gust", "0.3.1"]
    assert "p (float, neutral 0.0, severity 3 (default) 0.2, in [0, 1])" in res.stdout  # what a run uses
    assert "strength (float, default 0.3, in [0, 1])" in res.stdout  # not in the severity table
    assert "plugin 'gust' (rcrm-gust 0.3.1): stressor gust" in res.stdout
    bad_import = [r for r in rows if "plugin 'broken_import'" in r]
    bad_class = [r for r in rows if "plugin 'broken_class'" in r]
    assert bad_import == [
        "  plugin 'broken_import' (rcrm-broken-plugins 0.0.7) failed: "
        "ModuleNotFoundError: No module named 'not_a_real_dependency'"
    ]
    assert len(bad_class) == 1 and bad_class[0].startswith("  plugin 'broken_class' (rcrm-broken-plugins 0.0.7) failed: ")
    assert "stressor 'half-table' severities must map each level 0..5 (got [0, 1, 2, 3, 4])" in bad_class[0]
    # the other plugins keep working
    assert any(r.strip().startswith("action ") for r in rows) and "half-table" not in gust


def test_a_short_run_records_the_plugin_stressor(site, tmp_path):
    out = tmp_path / "run"
    res = run_cli("--suite", "spatial", "--backbone", "zero", "--tasks", "0", "--episodes", "1", "--max-steps", "30",
                  "--stress", "gust", "--severity", "5", "--workers", "0", "--no-progress", "--out", str(out),
                  env=env_for(site, *ALL))
    assert res.returncode == 0, res.stderr[-3000:]
    (record,) = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    (entry,) = record["stress"]
    assert (entry["name"], entry["version"], entry["channel"], entry["severity"]) == ("gust", "0.3.1", "action", 5)
    assert entry["params"] == {"p": 0.5, "strength": 0.3}
    assert 5 < entry["events"]["gust"] < 25 and len(entry["event_steps"]["gust"]) == entry["events"]["gust"]
    manifest = json.loads((out / "manifest.json").read_text())
    plugin = next(p for p in manifest["plugins"] if p["name"] == "gust")
    assert (plugin["distribution"], plugin["version"], plugin["error"]) == ("rcrm-gust", "0.3.1", None)
    assert manifest["stress"]["gust@5"][0]["origin"] == "rcrm-gust 0.3.1"


def test_runs_that_name_a_broken_plugin_exit_2(site, tmp_path):
    env = env_for(site, *ALL)
    named = run_cli("--suite", "spatial", "--backbone", "zero", "--stress", "half-table", "--out", str(tmp_path / "a"), env=env)
    assert named.returncode == 2
    assert named.stderr.strip().startswith("error: plugin 'broken_class' (rcrm-broken-plugins 0.0.7) failed: stressor 'half-table'")
    by_module = run_cli("--suite", "spatial", "--backbone", "zero", "--plugin", "rcrm_broken.bad_import",
                        "--out", str(tmp_path / "b"), env=env_for(site))
    assert by_module.returncode == 2
    assert by_module.stderr.strip() == (
        "error: plugin 'rcrm_broken.bad_import' (module rcrm_broken.bad_import) failed: "
        "ModuleNotFoundError: No module named 'not_a_real_dependency'"
    )
    unknown = run_cli("--suite", "spatial", "--backbone", "zero", "--stress", "wind", "--out", str(tmp_path / "c"), env=env)
    assert unknown.returncode == 2 and "unknown stressor 'wind'" in unknown.stderr
    assert "plugin 'broken_import' (rcrm-broken-plugins 0.0.7) failed" in unknown.stderr  # the likely culprit is named
    assert not any((tmp_path / d).exists() for d in "abc")


def test_a_name_in_the_plugin_variable_that_nothing_provides_is_reported(site):
    res = run_cli("list", env=env_for(site, "gusst"))
    assert res.returncode == 0
    assert "plugin 'gusst' (module gusst) failed: ImportError: RCRM_HARNESS_PLUGINS names 'gusst', but no installed" in res.stdout
