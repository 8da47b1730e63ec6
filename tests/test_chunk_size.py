"""One option sets a backbone's chunk: `chunk_size`, whatever the backbone (a longer chunk than declared is an error
record: tests/test_declarations.py)."""

from __future__ import annotations

import dataclasses

import pytest

from harness.interfaces.backbone import CHUNK_SIZE
from harness.errors import UsageError
from harness.interfaces.params import describe, parse_params, param, validate_defaults
from harness.interfaces.registry import build_registry
from tests.conftest import run_cli


def test_configurable_built_in_backbones_share_the_option_name():
    registry = build_registry()
    for name in ("scripted", "random", "replay", "openpi"):
        fields = {f.name for f in dataclasses.fields(registry.get("backbone", name).cls.Params)}
        assert CHUNK_SIZE in fields, name


def test_the_earlier_name_of_an_option_still_works_and_cannot_be_doubled():
    params_cls = build_registry().get("backbone", "openpi").cls.Params
    old = parse_params(params_cls, {"replan_steps": "3"}, owner="backbone openpi")
    new = parse_params(params_cls, {"chunk_size": "3"}, owner="backbone openpi")
    assert old == new and new.chunk_size == 3
    with pytest.raises(UsageError, match="replan_steps is the earlier name of chunk_size; give only chunk_size"):
        parse_params(params_cls, {"replan_steps": "3", "chunk_size": "4"}, owner="backbone openpi")
    # the user's own spelling is what a range error names
    with pytest.raises(UsageError, match=r"^backbone openpi.replan_steps=0: must be in \[1, 10000\]$"):
        parse_params(params_cls, {"replan_steps": "0"}, owner="backbone openpi")
    (row,) = [r for r in describe(params_cls) if r[0] == CHUNK_SIZE]
    assert row[4].endswith("(also accepted as replan_steps)")


def test_an_alias_that_is_another_parameters_name_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Clash:
        chunk_size: int = param(4, lo=1, hi=8, aliases=("steps",))
        steps: int = param(1, lo=1, hi=8)

    with pytest.raises(TypeError, match="alias 'steps' is another parameter's name"):
        validate_defaults(Clash, "clash")


def test_giving_both_names_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    out = tmp_path / "run"
    proc = run_cli("run", "--suite", "spatial", "--backbone", "openpi", "--backbone-opt", "replan_steps=3",
                   "--backbone-opt", "chunk_size=3", "--out", str(out), "--no-progress")
    assert proc.returncode == 2, proc.stderr
    assert "replan_steps is the earlier name of chunk_size; give only chunk_size" in proc.stderr
    assert not out.exists()
