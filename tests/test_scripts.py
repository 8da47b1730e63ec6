"""The measurement scripts in scripts/ speak the harness's rule for bad input: one line naming it, nothing half-done."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def test_stress_table_refuses_a_path_that_is_not_a_run_before_printing_anything(tmp_path: Path) -> None:
    # The learned-policy recipe hands it "$OUT"/s3/*, which stays literal when no stress stage ran.
    missing = tmp_path / "s3" / "*"
    done = subprocess.run([sys.executable, str(SCRIPTS / "stress_table.py"), str(missing)],
                          capture_output=True, text=True, cwd=SCRIPTS, timeout=120)
    assert done.returncode == 2
    assert done.stdout == ""  # no table header ahead of the refusal
    assert done.stderr.strip().splitlines() == [f"stress_table: {missing} is not a run directory (no manifest.json)"]


def _checkpoint_run(directory: Path, checkpoint: str, successes: int, *, inits: range = range(10),
                    episodes: int | None = None, stress_id: str = "none", init_seed: int | None = 2,
                    max_steps: int | None = None, resize: str = "64", errors: int = 0) -> Path:
    """An unguarded clean run of one checkpoint on fresh placements: its first `successes` episodes succeed, and its
    last `errors` episodes end in an exception."""
    import dataclasses

    from tests.report_runs import episode, manifest, write_run

    records = [dataclasses.replace(episode(0, i, "unguarded", i < successes, stress_id=stress_id), backbone="lerobot")
               for i in list(inits)[:episodes]]
    for k in range(len(records) - errors, len(records)):
        records[k] = dataclasses.replace(records[k], success=False,
                                         error={"type": "RuntimeError", "message": "the policy raised",
                                                "phase": "policy", "where": "act"})
    m = manifest(directory.name, tasks=[0], inits=inits, guard=None, backbone="zero")
    m["config"]["backbone_opts"] = [["path", f"{checkpoint}/pretrained_model"], ["resize", resize]]
    m["config"]["init_source"], m["config"]["init_seed"] = "fresh", init_seed
    m["config"]["max_steps"] = max_steps
    return write_run(directory, records, m)


def _select(*runs: Path, json_out: Path | None = None) -> subprocess.CompletedProcess:
    extra = ["--json", str(json_out)] if json_out else []
    return subprocess.run([sys.executable, str(SCRIPTS / "select_checkpoint.py"), *map(str, runs), *extra],
                          capture_output=True, text=True, cwd=SCRIPTS, timeout=120)


@pytest.mark.parametrize(("successes", "chosen"), [
    ((3, 7, 6), "002000"),   # an earlier checkpoint that did strictly better beats the last one
    ((3, 6, 6), "003000"),   # a tie goes to the later checkpoint: selection leaves "the last" only on evidence
    ((0, 0, 0), "003000"),   # nothing solved anywhere: the last, as without selection
    ((5, 1, 2), "001000"),
])
def test_select_checkpoint_picks_the_most_clean_successes_ties_to_the_latest(tmp_path, successes, chosen) -> None:
    runs = [_checkpoint_run(tmp_path / "select" / step, str(tmp_path / "ckpt" / step), k, errors=e)
            for step, k, e in zip(("001000", "002000", "003000"), successes, (0, 2, 0))]
    done = _select(*runs, json_out=tmp_path / "selected.json")
    assert done.returncode == 0, done.stderr
    result = json.loads((tmp_path / "selected.json").read_text())
    assert result["chosen"]["checkpoint"] == str(tmp_path / "ckpt" / chosen / "pretrained_model")
    assert [c["successes"] for c in result["candidates"]] == list(successes)
    assert all(c["episodes"] == 10 for c in result["candidates"])
    assert [c["errors"] for c in result["candidates"]] == [0, 2, 0]  # shown, and counted as the failures they are
    assert done.stdout.splitlines()[-1] == f"chosen: {result['chosen']['checkpoint']}"


@pytest.mark.parametrize(("change", "says"), [
    (dict(inits=range(12)), "was evaluated otherwise than"),
    (dict(init_seed=0), "init_seed 0 vs 2"),   # seed 0 = the demonstrations' own placements
    (dict(episodes=7), "has 7 of its 10 unguarded episodes"),
    (dict(stress_id="obs_noise@3"), "holds stressed episodes (obs_noise@3)"),
    (dict(max_steps=25), "max_steps 25 vs None"),            # another horizon
    (dict(resize="128"), "backbone_opts {'resize': '128'} vs {'resize': '64'}"),  # other pixels
])
def test_select_checkpoint_refuses_runs_that_do_not_compare_like_with_like(tmp_path, change, says) -> None:
    good = _checkpoint_run(tmp_path / "select" / "001000", str(tmp_path / "ckpt" / "001000"), 4)
    odd = _checkpoint_run(tmp_path / "select" / "002000", str(tmp_path / "ckpt" / "002000"), 9, **change)
    done = _select(good, odd, json_out=tmp_path / "selected.json")
    assert done.returncode == 2 and done.stdout == ""
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("select_checkpoint: ") and says in line
    assert not (tmp_path / "selected.json").exists()  # nothing written on a refusal


def test_select_checkpoint_refuses_a_path_that_is_not_a_run_and_the_same_checkpoint_twice(tmp_path) -> None:
    good = _checkpoint_run(tmp_path / "select" / "001000", str(tmp_path / "ckpt" / "001000"), 4)
    done = _select(good, tmp_path / "select" / "*")
    assert done.returncode == 2 and "is not a run directory (no manifest.json)" in done.stderr
    again = _checkpoint_run(tmp_path / "select" / "again", str(tmp_path / "ckpt" / "001000"), 4)
    done = _select(good, again)
    assert done.returncode == 2 and "two runs evaluate the same checkpoint" in done.stderr


def test_guard_tables_refuses_a_campaign_that_is_not_a_directory(tmp_path: Path) -> None:
    missing = tmp_path / "final"
    done = subprocess.run([sys.executable, str(SCRIPTS / "guard_tables.py"), str(missing)],
                          capture_output=True, text=True, cwd=SCRIPTS, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [f"guard_tables: {missing} is not a campaign directory"]


def test_recipe_selects_a_checkpoint_then_calibrates_and_evaluates_that_one(tmp_path: Path) -> None:
    """The recipe's stages after training, on two small random ACT policies saved as lerobot-train saves
    checkpoints, with 25-step episodes (MAX_STEPS: the wiring, not a number); then again with SELECT_INITS=none."""
    from tests.lerobot_policies import save_policy

    out = tmp_path / "learned"
    (out / "demos" / "meta").mkdir(parents=True)
    (out / "demos" / "meta" / "info.json").write_text("{}")  # the demos stage is done
    checkpoints = out / "train" / "checkpoints"
    for step in ("001000", "002000", "003000"):  # 003000 lies past STEPS (lowered): never a candidate
        # One action a query: the guard's calibration needs 20 clean chunks, which 25-step episodes then give.
        save_policy(checkpoints / step / "pretrained_model", "act", size=64, n_action_steps=1)
    # lerobot-train links `last` to the newest checkpoint; here it names the other one, so that a recipe evaluating
    # `last` instead of the selection's choice (ties go to the latest, 002000) would show.
    (checkpoints / "001000" / "training_state").mkdir()
    (checkpoints / "001000" / "training_state" / "training_step.json").write_text('{"step": 2000}')
    (checkpoints / "last").symlink_to("001000")
    env = dict(os.environ, OUT=str(out), TASK="0", SIZE="64", STEPS="2000", SELECT_INITS="fresh:1@2",
               CALIBRATION_INITS="fresh:1@1", EVAL_INITS="0", FAMILIES=" ", SWEEP_FAMILIES=" ", WORKERS="0",
               MAX_STEPS="25")
    done = subprocess.run(["bash", str(SCRIPTS / "learned_policy_recipe.sh")], capture_output=True, text=True,
                          env=env, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]

    def config(run: Path) -> dict:
        return json.loads((run / "manifest.json").read_text())["config"]

    select = out / "select" / "fresh_1_2-h25"  # a folder per validation setting: a changed one never reuses runs
    assert sorted(p.name for p in select.iterdir() if p.is_dir()) == ["001000", "002000"]
    for step in ("001000", "002000"):  # every saved checkpoint up to STEPS, on the validation placements, unguarded
        c = config(select / step)
        assert dict(c["backbone_opts"])["path"] == f"{checkpoints / step}/pretrained_model"
        assert (c["init_source"], c["init_seed"], c["inits"], c["guard"], c["max_steps"]) == ("fresh", 2, [0], None, 25)
    chosen = json.loads((select / "selected.json").read_text())["chosen"]
    assert chosen["checkpoint"] == f"{checkpoints / '002000'}/pretrained_model"  # 0/1 each: the latest
    evaluation = out / "eval" / "002000-cal_fresh_1_1-h25"  # every run in it uses that calibration
    assert f"recipe: evaluating checkpoint 002000 ({checkpoints / '002000'}) under {evaluation}" in done.stderr
    calibration = json.loads((evaluation / "calibration.json").read_text())
    # calibrated on its own placements, not the validation ones, with the chosen checkpoint
    assert (calibration["init_source"], calibration["init_seed"]) == ("fresh", 1)
    assert calibration["backbone_opts"]["path"] == chosen["checkpoint"]
    clean = config(evaluation / "clean")
    assert dict(clean["backbone_opts"])["path"] == chosen["checkpoint"]
    assert clean["calibration"] == str(evaluation / "calibration.json")
    assert (clean["init_source"], clean["inits"], clean["guard"]) == ("official", [0], "rcrm")
    # SELECT_INITS=none: no selection; `last` (001000 here) is evaluated, under the name selection would give it
    done = subprocess.run(["bash", str(SCRIPTS / "learned_policy_recipe.sh")], capture_output=True, text=True,
                          env=dict(env, SELECT_INITS="none"), timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert sorted(p.name for p in (out / "select").iterdir()) == ["fresh_1_2-h25"]  # nothing validated
    evaluation = out / "eval" / "001000-cal_fresh_1_1-h25"
    assert f"recipe: evaluating checkpoint 001000 ({checkpoints / '001000'}) under {evaluation}" in done.stderr
    last = f"{checkpoints / '001000'}/pretrained_model"
    assert json.loads((evaluation / "calibration.json").read_text())["backbone_opts"]["path"] == last
    assert dict(config(evaluation / "clean")["backbone_opts"])["path"] == last


def _average(*args: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPTS / "average_checkpoints.py"), *map(str, args)],
                          capture_output=True, text=True, cwd=SCRIPTS.parent, timeout=300)


def test_average_checkpoints_is_the_mean_of_one_runs_weights_and_loads_as_a_policy(tmp_path, spatial_suite) -> None:
    """Two checkpoints of one (constructed) run: weights apart, config equal but for the resumed run's
    `pretrained_path`. The output is their element-wise mean, and `--backbone lerobot` loads and runs it."""
    import torch
    from safetensors.torch import load_file, save_file

    from tests.backbone_helpers import libero_observation
    from tests.lerobot_policies import CONTEXT, loaded, save_policy

    first = save_policy(tmp_path / "001000" / "pretrained_model", "act", size=64)
    second = tmp_path / "002000" / "pretrained_model"
    save_policy(second, "act", size=64)
    weights = load_file(str(second / "model.safetensors"))
    torch.manual_seed(1)
    save_file({k: v + torch.randn_like(v) for k, v in weights.items()}, str(second / "model.safetensors"))
    config = json.loads((second / "config.json").read_text())
    config["pretrained_path"] = str(tmp_path / "last" / "pretrained_model")  # what a resumed run writes
    (second / "config.json").write_text(json.dumps(config))

    out = tmp_path / "averaged"
    done = _average(first.parent, second, "--out", out)  # a checkpoint folder or its pretrained_model
    assert done.returncode == 0, done.stderr
    a, b, mean = (load_file(str(f / "model.safetensors")) for f in (first, second, out))
    assert set(mean) == set(a) and any(not torch.equal(a[k], b[k]) for k in a)
    for k in a:
        torch.testing.assert_close(mean[k], (a[k] + b[k]) / 2)
    sources = json.loads((out / "averaged_from.json").read_text())["mean_of"]
    assert [s["path"] for s in sources] == [str(first.resolve()), str(second.resolve())]
    policy = loaded(out, resize=64)
    policy.reset("pick up the black bowl", CONTEXT)
    assert policy.act(libero_observation(spatial_suite)).shape[1] == 7

    # What is not one run's checkpoints is refused in one line, and nothing is written.
    other = save_policy(tmp_path / "diffusion", "diffusion")
    for args, says in (((first, other), "differ in config.json"), ((first, first.parent), "named twice"),
                       ((first, second), "exists"), ((first,), "at least two")):
        target = out if says == "exists" else tmp_path / "refused"
        done = _average(*args, "--out", target)
        assert done.returncode != 0 and says in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "refused").exists()
