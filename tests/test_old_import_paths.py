"""The import paths the README gives a plugin author (`harness.hookspecs`, `harness.params`, `harness.stressor`,
`harness.backbone`) keep working after the interfaces moved to `harness/interfaces/`: a plugin written against them
registers and its classes are the interfaces' own."""

from __future__ import annotations

import importlib
import textwrap

import pytest

from tests.conftest import run_cli

OLD_STYLE_PLUGIN = textwrap.dedent(
    """
    from dataclasses import dataclass

    import numpy as np

    from harness.backbone import Backbone, BackboneSpec
    from harness.hookspecs import hookimpl
    from harness.params import param
    from harness.stressor import ActionStressor


    @dataclass(frozen=True)
    class StillParams:
        hold: float = param(0.0, lo=0.0, hi=1.0, help="how much of the chunk to hold still")


    class StillStressor(ActionStressor):
        name = "old-paths-still"
        version = "1.0"
        summary = "zeroes a share of each chunk (written against the pre-move import paths)"
        Params = StillParams
        severities = {level: {"hold": level / 5} for level in range(6)}

        def action(self, chunk, rng, query):
            out = np.array(chunk, dtype=float)
            out[: int(len(out) * self.params.hold), :6] = 0.0
            return out


    class StillBackbone(Backbone):
        name = "old-paths-zero"
        version = "1.0"
        summary = "the dummy action (written against the pre-move import paths)"

        def spec(self):
            return BackboneSpec(chunk_size=1)

        def reset(self, instruction, context):
            pass

        def act(self, obs):
            return np.array([[0, 0, 0, 0, 0, 0, -1.0]])


    @hookimpl
    def register_stressors(register):
        register(StillStressor)


    @hookimpl
    def register_backbones(register):
        register(StillBackbone)
    """
)


@pytest.mark.parametrize("old, new", [
    ("harness.backbone", "harness.interfaces.backbone"),
    ("harness.hookspecs", "harness.interfaces.hookspecs"),
    ("harness.params", "harness.interfaces.params"),
    ("harness.stressor", "harness.interfaces.stressor"),
])
def test_each_old_path_says_where_its_module_lives_and_gives_its_names(old, new):
    moved, here = importlib.import_module(new), importlib.import_module(old)
    assert new in here.__doc__  # it says where the module lives now
    public = [n for n in vars(moved) if not n.startswith("__")]
    assert public and all(getattr(here, n) is getattr(moved, n) for n in public)
    with pytest.raises(AttributeError):
        here.no_such_name  # noqa: B018 - an unknown name stays an error, not a silent None


def test_a_plugin_written_against_the_old_paths_registers_and_runs(tmp_path):
    from harness.interfaces.registry import build_registry
    from harness.interfaces.stressor import ActionStressor

    module = tmp_path / "old_paths_plugin.py"
    module.write_text(OLD_STYLE_PLUGIN)
    registry = build_registry((str(module),))
    assert not [s.line() for s in registry.broken()]
    assert issubclass(registry.get("stressor", "old-paths-still").cls, ActionStressor)
    out = tmp_path / "run"
    proc = run_cli("run", "--suite", "spatial", "--tasks", "0", "--init", "0", "--max-steps", "4", "--workers", "0",
                   "--backbone", "old-paths-zero", "--stress", "old-paths-still", "--severity", "5",
                   "--plugin", str(module), "--no-progress", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (out / "records.jsonl").read_text().count('"old-paths-still"') == 1
