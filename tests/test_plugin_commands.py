"""A plugin's own subcommand (`register_commands`): it exists exactly when its plugin loads, it cannot replace a core
command, and a broken one takes nothing else down. RCRM-Guard's `rest` arrives this way."""

from __future__ import annotations

import textwrap

import pytest

from harness.cli import main
from tests.conftest import BUILTIN_PLUGINS

PLUGIN = textwrap.dedent(
    """
    import pathlib

    from harness.interfaces.command import Command
    from harness.interfaces.hookspecs import hookimpl

    # a side effect at import, counted: the module must run once however many registries load it
    with pathlib.Path(__file__).with_suffix(".loads").open("a") as loads:
        loads.write("x")


    class Echo(Command):
        name = "echo-word"
        version = "0.2"
        summary = "prints its word"

        @classmethod
        def add_parser(cls, sub):
            p = sub.add_parser(cls.name, help=cls.summary)
            p.add_argument("word")
            p.set_defaults(handler=cls.run)

        @staticmethod
        def run(args):
            # as `rest` does: the command resolves its extensions from a registry of its own
            from harness.interfaces.registry import build_registry

            build_registry(tuple(args.plugin))
            print("echo", args.word)
            return 3


    class Usurper(Command):
        name = "check"
        version = "0.1"

        @classmethod
        def add_parser(cls, sub):
            sub.add_parser(cls.name).set_defaults(handler=lambda args: 0)


    class HalfWay(Command):
        name = "half-way"
        version = "0.1"
        summary = "adds its parser and an alias, then fails"

        @classmethod
        def add_parser(cls, sub):
            sub.add_parser(cls.name, help=cls.summary, aliases=["hw"])
            raise ValueError("gave up after adding")


    class NoHandler(Command):
        name = "no-handler"
        version = "0.1"

        @classmethod
        def add_parser(cls, sub):
            sub.add_parser(cls.name, help="parses, but to nothing")


    class Broken(Command):
        name = "broken-parser"
        version = "0.1"

        @classmethod
        def add_parser(cls, sub):
            raise RuntimeError("no parser today")


    @hookimpl
    def register_commands(register):
        register(Echo)
        register(Usurper)
        register(Broken)
        register(HalfWay)
        register(NoHandler)
    """
)


def write_plugin(tmp_path):
    path = tmp_path / "echo_plugin.py"
    path.write_text(PLUGIN)
    return str(path)


def test_a_plugin_command_runs_through_the_cli_and_is_listed_with_its_plugin(tmp_path, capsys):
    plugin = write_plugin(tmp_path)
    assert main(["echo-word", "hello", "--plugin", plugin]) == 3
    assert "echo hello" in capsys.readouterr().out
    # the parser's registry and the command's own both load the file: it ran once (twice before the cache)
    assert (tmp_path / "echo_plugin.loads").read_text() == "x"
    # argparse's abbreviations of --plugin load the plugin too, or its command would be an invalid choice
    for argv in (["--plug", plugin], [f"--plu={plugin}"]):
        assert main(["echo-word", "again", *argv]) == 3
        assert "echo again" in capsys.readouterr().out
    assert main(["list", "--plugin", plugin]) == 0
    out = capsys.readouterr().out
    rows = [r.split() for r in out.splitlines()]
    assert ["echo-word", "0.2", "module", plugin, "prints", "its", "word"] in rows
    # the core's `check` stays the core's: the plugin's claim to it is refused against the plugin (its other
    # commands are kept: the row above), so its parser is never asked for
    line = next(r for r in out.splitlines() if f"plugin '{plugin}'" in r)
    assert "failed: command 'check' is a core command of rcrm-harness" in line


def test_without_its_plugin_the_command_does_not_exist(tmp_path, capsys):
    assert main(["echo-word", "hello"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'echo-word'" in err


def test_a_command_whose_parser_breaks_is_named_and_the_others_still_work(tmp_path, capsys):
    plugin = write_plugin(tmp_path)
    assert main(["broken-parser", "--plugin", plugin]) == 2
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error:")]
    assert "invalid choice: 'broken-parser'" in line
    assert f"command 'broken-parser' of plugin '{plugin}' could not add its parser: RuntimeError: no parser today" in line
    assert main(["echo-word", "still", "--plugin", plugin]) == 3
    # a parser that fails after adding itself (and an alias) leaves nothing behind: no help line, no alias that
    # would parse to a namespace without a handler; nor does one that sets no handler
    for argv, name, why in ((["hw"], "half-way", "ValueError: gave up after adding"),
                            (["no-handler"], "no-handler", "set_defaults(handler=...)")):
        assert main([*argv, f"--plugin={plugin}"]) == 2
        (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error:")]
        assert f"invalid choice: '{argv[0]}'" in line and f"command '{name}' of plugin '{plugin}'" in line and why in line
    with pytest.raises(SystemExit):
        main(["--help", "--plugin", plugin])
    listed = capsys.readouterr().out
    assert "echo-word" in listed and "prints its word" in listed
    assert "half-way" not in listed and "hw" not in listed.split() and "no-handler" not in listed


def test_rest_is_the_rcrm_guards_command_and_leaves_with_its_plugin(monkeypatch, capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    (line,) = [l for l in out.splitlines() if "plugin 'builtin_guards' (rcrm-harness" in l]
    assert "guard rcrm" in line and "command rest" in line
    without_guards = ",".join(p for p in BUILTIN_PLUGINS.split(",") if p != "builtin_guards")
    monkeypatch.setenv("RCRM_HARNESS_PLUGINS", without_guards)
    assert main(["rest", "--suite", "spatial"]) == 2
    assert "invalid choice: 'rest'" in capsys.readouterr().err
