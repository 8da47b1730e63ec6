"""The README's two commands are the ones CI and users run, and what it links to exists."""

from __future__ import annotations

import argparse
import re
import shlex

from harness.commands import run as run_command
from tests.conftest import REPO

README = (REPO / "README.md").read_text()


def opening_commands() -> list[str]:
    """The first two fenced bash blocks of the README, one command line each."""
    blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)[:2]
    return [b.strip() for b in blocks]


def test_ci_runs_exactly_the_readme_test_command():
    ci = (REPO / ".ci" / "run").read_text().strip().splitlines()
    main_job, test_command = opening_commands()
    assert ci[-1].strip() == test_command
    assert "pytest" in test_command and "--all" in test_command


def test_the_main_command_resolves_to_the_default_backbone_with_the_calibrated_guard():
    """Parses and resolves the README's main command as `run` would (running it takes minutes: CI's job does)."""
    main_job, _ = opening_commands()
    setup, run = main_job.split(" && ")
    assert setup == "./setup.sh"
    argv = shlex.split(run)
    assert argv[0] == ".venv/bin/rcrm-harness" and "--backbone" not in argv  # the embedded default
    parser = argparse.ArgumentParser()
    run_command.add_parser(parser.add_subparsers())
    config, _ = run_command.config_from_args(parser.parse_args(["run", *argv[1:]]))
    assert (config.backbone, config.guard, config.suite) == ("scripted", "rcrm", "libero_spatial")
    assert config.calibration is not None and config.calibration.endswith("scripted-libero_spatial.json.gz")
    assert config.init_source == "official" and config.action_bounds == "pass"


def test_every_relative_link_resolves():
    for doc in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if "://" in target:
                continue
            assert (doc.parent / target).exists(), f"{doc.name}: broken link {target}"
