"""Bad input exits 2 with one clear line and writes nothing; a non-empty run directory is never overwritten."""

from __future__ import annotations


from pathlib import Path

import pytest

from tests.conftest import run_cli

BASE = ["--suite", "spatial", "--backbone", "zero", "--tasks", "0", "--episodes", "1", "--max-steps", "3", "--workers", "0",
        "--no-progress"]


def error_lines(proc) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.startswith("error:")]


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--suite", "spatil"], "unknown suite 'spatil'. Did you mean 'spatial'?"),
        (["--suite", "spatial", "--tasks", "12"], "--tasks '12': index 12 is out of range (valid: 0-9)"),
        (["--suite", "spatial", "--tasks", "0,x"], "--tasks '0,x': 'x' is not an index or a range"),
        (["--suite", "spatial", "--episodes", "51"], "--episodes 51: must be in 1..50"),
        (["--suite", "spatial", "--init", "45-52"], "--init '45-52': index 50 is out of range (valid: 0-49)"),
        (["--suite", "spatial", "--backbone", "zer0"], "unknown backbone 'zer0'. Did you mean 'zero'?"),
        (["--suite", "spatial", "--guard", "rmcr"], "unknown guard 'rmcr'"),
        (["--suite", "spatial", "--backbone", "random", "--backbone-opt", "scale=2"],
         "backbone random.scale=2: must be in [0, 1]"),
        (["--suite", "spatial", "--backbone", "random", "--backbone-opt", "chunk=2"],
         "backbone random.chunk: unknown parameter"),
        (["--suite", "spatial", "--backbone-opt", "noequals"], "--backbone-opt 'noequals': expected key=value"),
        (["--suite", "spatial", "--stress", "nosuch"], "unknown stressor 'nosuch'"),
        (["--suite", "spatial", "--workers", "-1"], "--workers -1: must be >= 0"),
        (["--suite", "spatial", "--only-arm", "guarded"], "--only-arm guarded needs a guard: add --guard on"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, args, expected):
    # In-process (the same `main` the console script calls) to keep this table fast.
    from harness.cli import main

    out = tmp_path / "run"
    code = main([*args, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and expected in lines[0], err
    assert not out.exists()


def test_a_broken_plugin_named_by_the_run_is_reported(tmp_path):
    proc = run_cli("--suite", "spatial", "--plugin", "no_such_module_xyz", "--backbone", "xyz", "--out", str(tmp_path / "r"))
    (line,) = error_lines(proc)
    assert "plugin 'no_such_module_xyz'" in line and "ModuleNotFoundError" in line


def test_missing_suite_is_a_usage_error():
    proc = run_cli("run", "--backbone", "zero")
    assert proc.returncode == 2 and "--suite is required" in proc.stderr


def test_existing_run_directory_is_never_overwritten(tmp_path):
    out = tmp_path / "run"
    first = run_cli(*BASE, "--out", str(out))
    assert first.returncode == 0, first.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    again = run_cli(*BASE, "--out", str(out))
    assert again.returncode == 2
    (line,) = error_lines(again)
    assert f"run directory {out} is not empty: resume it with --resume {out}" in line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_resume_refuses_a_different_protocol(tmp_path):
    out = tmp_path / "run"
    assert run_cli(*BASE, "--out", str(out)).returncode == 0
    manifest = (out / "manifest.json").read_bytes()
    proc = run_cli(*[a if a != "3" else "4" for a in BASE], "--resume", str(out))
    assert proc.returncode == 2
    (line,) = error_lines(proc)
    assert "cannot resume" in line and "max_steps: 3 vs 4" in line
    assert (out / "manifest.json").read_bytes() == manifest


def test_list_shows_every_kind_with_its_origin():
    proc = run_cli("list")
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for header in ("suites (", "backbones (", "stressors (", "guards (", "commands (", "plugins:"):
        assert header in text
    zero_line = next(line for line in text.splitlines() if line.strip().startswith("zero "))
    assert "rcrm-harness 0.1.0" in zero_line
    assert "libero_spatial" in text and "aliases spatial" in text


@pytest.mark.parametrize("guard, expected", [
    ("identity", "--calibration calib.json: guard identity does not use a calibration file; drop --calibration"),
    ("off", "--calibration calib.json: there is no guard to calibrate (--guard off)"),
])
def test_a_calibration_for_a_guard_that_does_not_use_one_is_refused(tmp_path, capsys, guard, expected):
    from harness.cli import main

    out = tmp_path / "run"
    assert main([*BASE, "--guard", guard, "--calibration", "calib.json", "--out", str(out)]) == 2
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error:")]
    assert expected in line and not out.exists()


def test_an_unusable_out_is_one_line_and_exit_2(tmp_path, capsys):
    from harness.cli import main

    a_file = tmp_path / "file"
    a_file.write_text("keep me")
    cases = [(a_file / "run", f"{a_file} is a file, so no directory can be made under it"),
             (a_file, f"{a_file} is a file, not a directory"),
             # not writable even by root: /sys refuses new entries ("cannot create it" or "not writable")
             (Path("/sys/rcrm-harness-test/run"), "choose another --out")]
    for out, expected in cases:
        assert main([*BASE, "--out", str(out)]) == 2, out
        (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error:")]
        assert expected in line and line.startswith(f"error: --out {out}: "), line
    calibrate = run_cli("calibrate", "--suite", "spatial", "--out", str(a_file / "calibration.json"))
    (line,) = error_lines(calibrate)
    assert calibrate.returncode == 2 and f"{a_file} is a file, not a directory" in line
    assert a_file.read_text() == "keep me"


def test_run_help_states_every_default():
    from harness.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    options = [a for a in sub.choices["run"]._actions if a.option_strings and a.dest != "help"]
    undocumented = [a.option_strings[0] for a in options if not a.help or not ("default" in a.help or "required" in a.help)]
    assert undocumented == []
    executor = next(a for a in options if a.dest == "executor")
    assert "Ray" in executor.help and "local" in executor.help


def test_calibrate_spells_out_and_resume_as_run_does(tmp_path):
    out = tmp_path / "calibration.json"
    both = run_cli("calibrate", "--suite", "spatial", "--out", str(out), "--resume", str(tmp_path / "other.json"))
    (line,) = error_lines(both)
    assert both.returncode == 2 and f"--resume {tmp_path / 'other.json'} and --out {out} name different files" in line
    run_both = run_cli("run", "--suite", "spatial", "--out", str(tmp_path / "a"), "--resume", str(tmp_path / "b"))
    (line,) = error_lines(run_both)
    assert run_both.returncode == 2 and "name different directories" in line
