"""The README's "evaluate your own policy" commands, run as written on a tiny LeRobot policy this test builds.

The block after `<!-- own-policy -->` is taken line by line: its first line sets POLICY and OUT (replaced by the
test's folders), every other line is one `rcrm-harness` command. Only the scope is narrowed, by arguments appended
to the commands that take them (one task, one placement or init state, a short horizon, in-process workers), so that
a README edit that breaks a command, renames an option or drops a step fails here."""

from __future__ import annotations

import json
import re
import shlex

import pytest

import lerobot  # noqa: F401  (no skip: the README's test command installs every extra)

from tests.conftest import REPO, run_cli
from tests.lerobot_policies import save_policy

HORIZON = "24"
NARROW = {  # appended to each subcommand that takes them; argparse keeps the last value of a repeated option
    "calibrate": ["--tasks", "0", "--init", "fresh:1", "--max-steps", HORIZON, "--workers", "0", "--no-progress"],
    "run": ["--tasks", "0", "--init", "0", "--max-steps", HORIZON, "--workers", "0", "--no-progress"],
}


def own_policy_block(text: str) -> list[str]:
    """The fenced bash block right after the `<!-- own-policy -->` marker, one logical line per entry."""
    match = re.search(r"<!-- own-policy -->\s*```bash\n(.*?)```", text, flags=re.S)
    assert match, "README.md: no fenced bash block after <!-- own-policy -->"
    return [ln.strip() for ln in match.group(1).replace("\\\n", " ").splitlines() if ln.strip()]


def commands(lines: list[str], policy: str, out: str) -> list[list[str]]:
    """The block's rcrm-harness commands as argv lists, POLICY and OUT substituted."""
    assert re.fullmatch(r"POLICY=\S+;? OUT=\S+", lines[0]), f"the block's first line should set POLICY and OUT: {lines[0]}"
    argvs = []
    for line in lines[1:]:
        argv = [a.replace("$POLICY", policy).replace("$OUT", out) for a in shlex.split(line, comments=True)]
        assert argv[0] == ".venv/bin/rcrm-harness", f"not an rcrm-harness command: {line}"
        assert not any("$" in a for a in argv), f"unsubstituted variable in: {line}"
        argvs.append(argv[1:])
    return argvs


def test_the_marked_block_parses_into_the_five_steps():
    lines = own_policy_block((REPO / "README.md").read_text())
    steps = [argv[0] for argv in commands(lines, "P", "O")]
    assert steps == ["calibrate", "run", "run", "check", "report"]


def test_the_readme_own_policy_commands_run_on_a_tiny_lerobot_policy(tmp_path):
    # Random weights, saved as LeRobot's training saves a policy; one action a query, so that the short calibration
    # episode holds the 20 clean chunks a calibration needs.
    policy = save_policy(tmp_path / "policy", "act", n_action_steps=1)
    out = tmp_path / "runs"
    argvs = commands(own_policy_block((REPO / "README.md").read_text()), str(policy), str(out))
    results = {}
    for argv in argvs:
        full = [*argv, *NARROW.get(argv[0], [])]
        res = run_cli(*full, env={"HF_HUB_OFFLINE": "1"}, timeout=600)
        results[" ".join(argv[:1] + argv[-2:])] = res
        if argv[0] == "check":
            # one pair cannot show non-inferiority: the gate must say so (exit 3), not pass
            assert res.returncode == 3, res.stdout + res.stderr[-2000:]
            assert res.stdout.startswith("INCONCLUSIVE (none, 1 pairs;"), res.stdout
        else:
            assert res.returncode == 0, f"{' '.join(full)}\n{res.stderr[-3000:]}"

    calibration = json.loads((out / "calibration.json").read_text())
    assert calibration["stats"]["episodes"] == 1 and calibration["stats"]["chunks"] == int(HORIZON)
    for name, stress in (("clean", "none"), ("action", "action@3")):
        run_dir = out / name
        records = [json.loads(ln) for ln in (run_dir / "records.jsonl").read_text().splitlines()]
        assert sorted(r["arm"] for r in records) == ["guarded", "unguarded"]
        assert {r["backbone"] for r in records} == {"lerobot"} and all(r["error"] is None for r in records)
        assert all(r["steps"] == int(HORIZON) for r in records)  # a random policy never succeeds early
        assert len({r["pair_key"] for r in records}) == 1
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["conditions"][stress]["paired"] is not None
        manifest = json.loads((run_dir / "manifest.json").read_text())
        assert manifest["backbone"]["loaded"]["describe"]["checkpoint"] == str(policy.resolve())
        printed = next(res for key, res in results.items() if key.endswith(str(run_dir))).stderr
        assert f"stress {stress}: guarded 0/1, unguarded 0/1, paired difference (guarded - unguarded) +0.0 pp" in printed
        assert f"records: {run_dir / 'records.jsonl'}" in printed
        assert (run_dir / "report.md").exists() and (run_dir / "report.html").exists()


@pytest.mark.parametrize("broken", ["POLICY=x", "OUT=y; POLICY=x"])
def test_a_block_without_its_settings_line_is_refused(broken):
    with pytest.raises(AssertionError, match="should set POLICY and OUT"):
        commands([broken, ".venv/bin/rcrm-harness list"], "P", "O")
