"""A third-party guard takes part in everything RCRM-Guard does through the `Guard` interface alone: its parameter
and calibration check before anything is written, its default calibration, its record label, its start-up note, and
`rcrm-harness calibrate` (recording options, the calibration document, the scenes it was fitted on).

The guard is written here and loaded as any unpackaged plugin is (`--plugin FILE`, a `register_guards` hook)."""

from __future__ import annotations

import json
import textwrap

from harness.results.records import read_records
from tests.conftest import run_cli

PLUGIN = textwrap.dedent('''
    import json
    from dataclasses import dataclass
    from pathlib import Path

    from harness.errors import UsageError
    from harness.interfaces.guard import Guard
    from harness.interfaces.hookspecs import hookimpl
    from harness.infra.init_source import init_key
    from harness.interfaces.params import param

    KIND = "counter-calibration"


    @dataclass(frozen=True)
    class CounterParams:
        mode: str = param("act", choices=("act", "record"), help="record: calibrate (count, change nothing)")


    class CounterGuard(Guard):
        """Counts the chunks it reviews and changes none."""

        name = "counter"
        version = "0.3"
        summary = "test guard: counts chunks"
        Params = CounterParams
        uses_calibration = True
        recording_opts = (("mode", "record"),)

        @classmethod
        def check_params(cls, params, calibration):
            if calibration and json.loads(Path(calibration).read_text()).get("type") != KIND:
                raise UsageError(f"--calibration {calibration}: not a counter calibration; run "
                                 f"`rcrm-harness calibrate --guard counter`")

        @classmethod
        def default_calibration(cls, guard_opts, backbone, backbone_opts, suite):
            if guard_opts.get("mode") == "record":
                return None
            path = Path(__file__).with_name(f"counter-{backbone}-{suite}.json")
            return str(path) if path.is_file() else None

        @classmethod
        def calibration_note(cls, calibration):
            return f"counter calibration: {calibration}"

        @classmethod
        def record_label(cls, params):
            return f"counter:{params.mode}"

        @classmethod
        def calibration_episodes(cls, calibration_path):
            return set(json.loads(Path(calibration_path).read_text())["scenes"])

        @classmethod
        def calibration_document(cls, guarded, meta):
            episodes = [{"task": r.task_id, "init": r.init_index, "chunks": r.guard_report["chunks"]} for r in guarded]
            return {"type": KIND, **meta, "episodes": episodes, "skipped": [],
                    "scenes": [init_key(r.suite, r.task_id, r.init_source, r.init_index, r.init_seed) for r in guarded],
                    "stats": {"episodes": len(guarded), "successes": sum(r.success for r in guarded),
                              "chunks": sum(e["chunks"] for e in episodes)}}

        def reset(self, instruction, context):
            self.chunks = 0

        def review(self, chunk, obs, requery):
            self.chunks += 1
            return chunk

        def report(self):
            return {"chunks": self.chunks, "interventions": 0, "extra_queries": 0}


    @hookimpl
    def register_guards(register):
        register(CounterGuard)
''')

SHORT = ("--suite", "spatial", "--tasks", "0", "--init", "fresh:1", "--max-steps", "12", "--workers", "1",
         "--no-progress")


def test_a_third_party_guard_calibrates_checks_and_labels_through_its_interface(tmp_path):
    plugin = tmp_path / "counter_guard.py"
    plugin.write_text(PLUGIN)
    # Where the guard looks for its default calibration: next to its own module.
    calibration = tmp_path / "counter-scripted-libero_spatial.json"
    made = run_cli("calibrate", *SHORT, "--guard", "counter", "--plugin", str(plugin), "--out", str(calibration))
    assert made.returncode == 0, made.stderr
    doc = json.loads(calibration.read_text())
    assert doc["type"] == "counter-calibration" and doc["guard_version"] == "0.3"
    assert doc["stats"]["episodes"] == 1 and doc["stats"]["chunks"] > 0
    recorded = read_records(calibration.with_suffix(".run") / "records.jsonl")
    assert {r.guard for r in recorded if r.arm == "guarded"} == {"counter:record"}

    out = tmp_path / "run"
    run = run_cli("run", *SHORT, "--guard", "counter", "--plugin", str(plugin), "--out", str(out))
    assert run.returncode == 0, run.stderr
    assert f"counter calibration: {calibration}" in run.stderr  # its default, found by the guard itself
    guarded = [r for r in read_records(out / "records.jsonl") if r.arm == "guarded"]
    assert [r.guard for r in guarded] == ["counter:act"]
    # The run evaluates on the scene the calibration was fitted on: the guard's own `calibration_episodes` says so.
    assert all(r.calibration_overlap for r in read_records(out / "records.jsonl"))
    assert "calibration was fitted on" in run.stderr

    # The guard's own check refuses a file that is not its calibration, before anything is written.
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"type": "something-else"}))
    refused = run_cli("run", *SHORT, "--guard", "counter", "--plugin", str(plugin), "--calibration", str(wrong),
                      "--out", str(tmp_path / "refused"))
    assert refused.returncode == 2
    assert [x for x in refused.stderr.splitlines() if x.startswith("error:")] == [
        f"error: --calibration {wrong}: not a counter calibration; run `rcrm-harness calibrate --guard counter`"]
    assert not (tmp_path / "refused").exists()


def test_calibrate_refuses_a_guard_with_nothing_to_calibrate(tmp_path):
    proc = run_cli("calibrate", *SHORT, "--guard", "identity", "--out", str(tmp_path / "c.json"))
    assert proc.returncode == 2
    assert "--guard identity: this guard has nothing to calibrate" in proc.stderr
    assert not (tmp_path / "c.json").exists() and not (tmp_path / "c.run").exists()
