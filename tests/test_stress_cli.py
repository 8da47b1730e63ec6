"""Stressors through the real CLI: every built-in at severity 0 equals no stress record for record, severity 3 reaches
the backbone, bad parameters exit 2 naming the parameter and its range, and `--plugin` loads a local module."""

from __future__ import annotations

import json
import textwrap

import pytest

from harness.cli import main as cli_main
from harness.stress.builtin import BUILTIN_STRESSORS
from harness.stress.language import SUFFIXES
from tests.conftest import run_cli

PROBE = textwrap.dedent(
    '''
    """A test backbone reading both cameras, proprio and the instruction: any input byte changes its actions."""
    import hashlib

    import numpy as np

    from harness.interfaces.backbone import Backbone, BackboneSpec
    from harness.interfaces.hookspecs import hookimpl


    class Probe(Backbone):
        name = "stress-probe"
        version = "0.1"
        summary = "hashes every input it reads into its actions"

        def spec(self):
            return BackboneSpec(chunk_size=8, cameras=("agentview", "robot0_eye_in_hand"), proprio=True)

        def reset(self, instruction, context):
            self.instruction = instruction

        def act(self, obs):
            h = hashlib.blake2b(self.instruction.encode())
            for cam in sorted(obs.images):
                h.update(np.ascontiguousarray(obs.images[cam]).tobytes())
            h.update(np.asarray(obs.proprio, dtype=np.float64).tobytes())
            phase = int.from_bytes(h.digest()[:4], "little") / 2**32 * 2 * np.pi
            t = obs.step + np.arange(8)
            chunk = np.zeros((8, 7))
            chunk[:, 0] = 0.3 * np.sin(t / 6 + phase)
            chunk[:, 1] = 0.3 * np.cos(t / 6 + phase)
            chunk[:, 2] = -0.1
            chunk[:, 6] = -1.0
            return chunk


    @hookimpl
    def register_backbones(register):
        register(Probe)
    '''
)
# Language stressors last but one and the suffix last, so the record's instruction ends with the suffix.
ORDER = [c.name for c in BUILTIN_STRESSORS if c.channel != "instruction"] + ["lang-paraphrase", "lang-blank", "lang-suffix"]
IGNORED = {"run_id", "stress", "stress_id", "pair_key", "wall_s", "backbone_s", "guard_report"}


@pytest.fixture(scope="module")
def probe_env(tmp_path_factory):
    folder = tmp_path_factory.mktemp("probe")
    (folder / "stress_probe.py").write_text(PROBE)
    return {"PYTHONPATH": str(folder)}


def _records(run_dir):
    return [json.loads(line) for line in (run_dir / "records.jsonl").read_text().splitlines()]


def test_local_plugin_module_is_listed_with_its_origin(probe_env):
    res = run_cli("list", "--plugin", "stress_probe", env=probe_env)
    assert res.returncode == 0, res.stderr
    line = next(line for line in res.stdout.splitlines() if line.strip().startswith("stress-probe"))
    assert "module stress_probe" in line
    assert "plugin 'stress_probe' (module stress_probe): backbone stress-probe" in res.stdout
    for cls in BUILTIN_STRESSORS:  # every built-in stressor, with its origin
        assert any(row.split()[:3] == [cls.name, cls.version, "rcrm-harness"] for row in res.stdout.splitlines()), cls.name


@pytest.fixture(scope="module")
def runs(tmp_path_factory, probe_env):
    out = tmp_path_factory.mktemp("cli-stress")
    common = ["--suite", "spatial", "--backbone", "stress-probe", "--plugin", "stress_probe", "--tasks", "0",
              "--episodes", "1", "--max-steps", "16", "--workers", "0", "--no-progress"]
    # Severity 3 first, then 0 on the same env: the unperturbed episode follows a perturbed one.
    stressed = run_cli(*common, "--stress", ",".join(ORDER), "--severity", "3,0", "--out", str(out / "all"), env=probe_env)
    assert stressed.returncode == 0, stressed.stderr[-3000:]
    clean = run_cli(*common, "--out", str(out / "none"), env=probe_env)
    assert clean.returncode == 0, clean.stderr[-3000:]
    return out


def test_severity_zero_equals_no_stress_record_for_record(runs):
    sev3, sev0 = _records(runs / "all")
    (none,) = _records(runs / "none")
    assert sev0["stress_id"].endswith("lang-suffix@0") and none["stress_id"] == "none"
    assert {k: v for k, v in sev0.items() if k not in IGNORED} == {k: v for k, v in none.items() if k not in IGNORED}
    assert all(entry["events"] == {} for entry in sev0["stress"])
    assert sev3["actions_digest"] != none["actions_digest"]


def test_severity_three_reaches_the_backbone_and_is_recorded(runs):
    sev3, _ = _records(runs / "all")
    assert sev3["error"] is None
    assert sev3["instruction"].endswith(SUFFIXES[3])  # what the backbone received
    assert sev3["original_instruction"] == "pick up the black bowl between the plate and the ramekin and place it on the plate"
    by_name = {e["name"]: e for e in sev3["stress"]}
    assert sorted(by_name) == sorted(ORDER)
    for name in ("action", "obs-noise", "visual-patch", "proprio-noise", "lang-suffix", "sim-camera", "sim-light",
                 "sim-joints", "sim-objects", "action-delay", "action-bias"):
        assert by_name[name]["events"], name
    assert by_name["action"]["params"]["burst_p"] == 0.04 and by_name["action"]["severity"] == 3
    manifest = json.loads((runs / "all" / "manifest.json").read_text())
    listed = next(v for k, v in manifest["stress"].items() if "@3" in k)
    assert [e["name"] for e in listed] == ORDER and all(e["origin"] == "rcrm-harness 0.1.0" for e in listed)
    assert any(p["name"] == "builtin_stressors" and len(p["provides"]) == len(BUILTIN_STRESSORS) for p in manifest["plugins"])


def test_list_params_shows_the_values_a_run_records(runs):
    """`list --params` prints, beside each parameter's neutral value, the value a run at the default severity uses:
    exactly the resolved parameters the record carries."""
    listed = run_cli("list", "--params")
    assert listed.returncode == 0, listed.stderr
    rows = listed.stdout.splitlines()
    sev3, _ = _records(runs / "all")
    checked = 0
    for entry in sev3["stress"]:
        cls = next(c for c in BUILTIN_STRESSORS if c.name == entry["name"])
        if cls.default_severity != 3:
            continue
        start = next(i for i, row in enumerate(rows) if row.split()[:1] == [cls.name])
        block = [row.strip() for row in rows[start + 1:] if row.startswith("      ")][: len(entry["params"])]
        for name, value in entry["params"].items():
            shown = repr(tuple(value) if isinstance(value, list) else value)
            line = next(row for row in block if row.startswith(f"{name} ("))
            if name in cls.severities[3]:
                assert f"neutral {cls.severities[0][name]!r}, severity 3 (default) {shown}," in line, line
            else:
                assert f", default {shown}," in line, line
            checked += 1
    assert checked > 30


@pytest.mark.parametrize(
    "args, message",
    [
        (["--stress", "action", "--stress-opt", "action.burst_p=1.5"], "action.burst_p=1.5: must be in [0, 1]"),
        (["--stress", "action", "--stress-opt", "action.burst_p=often"], "action.burst_p=often: expected a number in [0, 1]"),
        (["--stress", "action", "--stress-opt", "action.delay=0.5"], "action.delay=0.5: expected an integer in [0, 16]"),
        (["--stress", "action", "--stress-opt", "action.burst=0.1"], "action.burst: unknown parameter. Did you mean 'burst_p'?"),
        (["--stress", "obs-noise", "--stress-opt", "obs-noise.camera=front"], "obs-noise.camera=front: must be one of agentview, robot0_eye_in_hand, both"),
        (["--stress", "action", "--stress-opt", "action-burst.p=0.1"], "stressor 'action-burst' is not in --stress action"),
        (["--stress", "acton"], "unknown stressor 'acton'. Did you mean 'action'?"),
        (["--stress", "action", "--severity", "6"], "index 6 is out of range (valid: 0-5)"),
        (["--stress", "action,action"], "action is given twice"),
    ],
)
def test_bad_parameters_exit_2_naming_the_parameter(args, message, tmp_path, capsys):
    # In-process `main()` (the CLI's own entry point) keeps this fast; the subprocess test below checks the exit code
    # a shell sees.
    code = cli_main(["--suite", "spatial", "--backbone", "zero", *args, "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "run").exists()  # nothing written


def test_bad_parameter_exit_code_in_a_real_process(tmp_path):
    res = run_cli("--suite", "spatial", "--stress", "action", "--stress-opt", "action.burst_p=1.5", "--out", str(tmp_path))
    assert res.returncode == 2
    assert res.stderr.strip() == "error: action.burst_p=1.5: must be in [0, 1]"
