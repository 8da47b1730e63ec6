"""scripts/sample_tables.py: the sample guard's published tables (the ceiling against K, the oracle's action error
against k, the verifier's card, the paired table) say what constructed records hold, mark privileged runs, and change
when one outcome does. Records are real `EpisodeRecord`s with chosen outcomes in real manifests (tests/report_runs)."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from tests.conftest import REPO
from tests.report_runs import episode, manifest, write_run

INITS = range(10)
UNGUARDED = [True, True, True, True, False, False, False, False, False, False]  # 4/10


def tables():
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import sample_tables
    finally:
        sys.path.remove(str(REPO / "scripts"))
    return sample_tables


def sample_run(directory: Path, selector: str, k: int, guarded: list[bool], *, privileged: bool | None = None,
               distances: list[float] | None = None, stress: str = "none") -> Path:
    """A paired run of `--guard sample` on task 1, init 0-9: UNGUARDED and `guarded` outcomes; with `distances`,
    every guarded episode holds one labelled decision whose candidates lie at those distances, the first chosen."""
    privileged = selector == "expert" if privileged is None else privileged
    records = []
    for init, (u, g) in enumerate(zip(UNGUARDED, guarded)):
        records.append(episode(1, init, "unguarded", u, run_id=directory.name, guard="sample", stress_id=stress))
        rec = episode(1, init, "guarded", g, run_id=directory.name, guard="sample", stress_id=stress)
        decision = {"step": 0, "k": k, "chosen": 0, "spread": {"pairwise": 0.2, "axis_std": [0.0] * 7}}
        if selector == "rollout":
            decision["simulated"] = [[0, False, 220], [1, True, 100]] if g else [[0, False, 220]]
        if distances is not None:
            decision |= {"action_error": min(distances), "distances": list(distances)}
        report = dict(rec.guard_report or {}) | {"name": "sample", "k": k, "selector": selector,
                                                 "proposal": "perturb", "decisions": [decision]}
        records.append(dataclasses.replace(rec, guard_report=report, privileged=privileged))
    family = stress.split("@")[0]
    m = manifest(directory.name, tasks=[1], inits=INITS, guard="sample", stress=None if stress == "none" else {
        stress: [{"name": family, "version": "1.0", "channel": "observation", "severity": 3, "params": {},
                  "origin": "constructed"}]})
    m["protocol"]["guard_opts"] = {"k": str(k), "proposal": "perturb", "selector": selector}
    m["guard"]["options"] = dict(m["protocol"]["guard_opts"])
    m["guard"]["privileged"] = privileged
    return write_run(directory, records, m)


def published(tmp_path: Path, ceiling: list[bool], verifier: list[bool], rand: list[bool]) -> Path:
    root = tmp_path / "published"
    sample_run(root / "ceiling-k8", "expert", 8, ceiling, distances=[0.5, 0.4, 0.3, 0.2, 0.6, 0.7, 0.8, 0.1])
    sample_run(root / "verifier-k8", "verifier", 8, verifier)
    sample_run(root / "random-k8", "random", 8, rand)
    return root


CEILING = [True, True, True, True, True, True, True, False, False, False]   # 7/10: 3 won, 0 lost
VERIFIER = [True, True, True, False, True, True, False, False, False, False]  # 5/10: 2 won, 1 lost
RANDOM = [True, True, True, True, False, False, False, False, False, False]   # 4/10: 0 won, 0 lost


def row(table: str, *needles: str) -> str:
    hits = [line for line in table.splitlines() if all(n in line for n in needles)]
    assert len(hits) == 1, (needles, table)
    return hits[0]


def test_ceiling_table_counts_the_pairs_and_says_privileged(tmp_path):
    root = published(tmp_path, CEILING, VERIFIER, RANDOM)
    text = tables().sample_ceiling(root)
    k8 = row(text, "| 8 |")
    assert "7/10 = 70.0%" in k8 and "4/10 = 40.0%" in k8 and "3 / 0" in k8 and "(privileged)" in text
    assert "| perturb sigma 0.1 |" in k8
    assert "| 0.250 |" in k8  # exact McNemar two-sided p of 3 / 0 discordant pairs
    assert "| 0.100 |" in k8  # the action error: the chosen (nearest) candidate's distance
    k1 = row(text, "| 1 |", "the unguarded arm")
    assert "4/10 = 40.0%" in k1
    curve = tables().sample_action_error(root)
    assert "| 1 | 0.500 |" in curve and "| 2 | 0.400 |" in curve and "| 4 | 0.200 |" in curve
    assert "| 8 | 0.100 |" in curve


def test_paired_table_gives_each_selector_against_the_same_unguarded_pairs(tmp_path):
    root = published(tmp_path, CEILING, VERIFIER, RANDOM)
    text = tables().verifier_paired(root)
    assert "4/10 = 40.0%" in row(text, "policy alone (unguarded)")
    verifier = row(text, "learned verifier")
    assert "5/10 = 50.0%" in verifier and "2 / 1" in verifier and "+0.33" in verifier  # (50-40)/(70-40)
    assert "+0.00" in row(text, "random of K") and "(privileged)" not in row(text, "random of K")
    assert "3 / 0" in row(text, "privileged ceiling) (")
    assert "+30.0 points" in text
    below = tables().verifier_paired(published(tmp_path / "below", RANDOM[:4] + [False] * 6, VERIFIER, RANDOM))
    assert "no gain to share" in row(below, "learned verifier")  # a ceiling under the policy: no share


def test_a_changed_outcome_or_a_privileged_control_shows(tmp_path):
    base = tables().verifier_paired(published(tmp_path / "a", CEILING, VERIFIER, RANDOM))
    edited = VERIFIER.copy()
    edited[9] = True
    changed = tables().verifier_paired(published(tmp_path / "b", CEILING, edited, RANDOM))
    assert changed != base and "6/10 = 60.0%" in row(changed, "learned verifier")
    root = tmp_path / "c"
    published(root, CEILING, VERIFIER, RANDOM)
    sample_run(root / "random-k8", "random", 8, RANDOM, privileged=True)  # a control that read the simulator
    assert "(privileged)" in row(tables().verifier_paired(root), "random of K")


def test_verifier_card_reads_the_card_published_beside_the_run(tmp_path):
    root = published(tmp_path, CEILING, VERIFIER, RANDOM)
    assert "no published run" in tables().verifier_card(root)
    card = {"rounds": 3, "data_digest": "ab" * 32, "card": {
        "data": {"queries": 400, "queries_kept": 380},
        "heldout": {"episodes": 15, "queries": 95, "pairwise_accuracy": 0.61, "top1_accuracy": 0.3,
                    "top1_chance": 0.125, "distance_to_expert": {"verifier_pick": 0.3, "first_candidate": 0.35,
                                                                 "random_candidate": 0.36, "nearest_candidate": 0.2},
                    "value": {"auc_failure": 0.7, "brier_failure": 0.2, "brier_base_rate": 0.24}},
        "train": {"episodes": 45, "queries": 285, "pairwise_accuracy": 0.7, "top1_accuracy": 0.4}}}
    (root / "verifier-k8" / "verifier.card.json").write_text(json.dumps(card))
    text = tables().verifier_card(root)
    assert "0.610" in row(text, "pairwise accuracy") and "0.700" in row(text, "pairwise accuracy")
    assert "380 of 400" in text and "3 / abababababab" in text


def test_a_stressed_run_says_its_condition_and_keeps_its_own_unguarded_pairs(tmp_path):
    root = published(tmp_path, CEILING, VERIFIER, RANDOM)
    sample_run(root / "ceiling-fog", "expert", 8, [True] * 10, stress="obs-fog@3")
    text = tables().sample_ceiling(root)
    fog = row(text, "| 8 |", "`obs-fog@3`")
    assert "10/10 = 100.0%" in fog and "4/10 = 40.0%" in fog and "6 / 0" in fog
    assert "4/10" in row(text, "| 1 |", "unguarded arm", "`obs-fog@3`")
    assert "`obs-fog@3`" in row(tables().verifier_paired(root), "policy alone (unguarded)", "obs-fog")


def test_lost_pairs_lists_each_lost_pair_with_what_its_decisions_say(tmp_path):
    # VERIFIER loses init 3 (the unguarded arm solved it); its decision executed candidate 0, so no other candidate
    root = published(tmp_path, CEILING, VERIFIER, RANDOM)
    text = tables().sample_lost_pairs(root)
    lost = row(text, "`verifier-k8`")
    assert "| 1 / official 3 |" in lost and "| 0 of 1 |" in lost
    assert "`ceiling-k8`" not in text and "`random-k8`" not in text  # they lost no pair
    # a lost pair whose guard executed another candidate says so, with the verifier's score margin
    rec_path = root / "verifier-k8" / "records.jsonl"
    lines = [json.loads(x) for x in rec_path.read_text().splitlines()]
    for r in lines:
        if r["arm"] == "guarded" and r["init_index"] == 3:
            r["guard_report"]["decisions"][0] |= {"chosen": 2, "scores": [-0.5, 0.0, 0.75, -0.25]}
    rec_path.write_text("".join(json.dumps(r) + "\n" for r in lines))
    lost = row(tables().sample_lost_pairs(root), "`verifier-k8`")
    assert "| 1 of 1 |" in lost and "| 1.250 |" in lost


def rollout_run(directory: Path, guarded: list[bool], *, held: bool = True) -> Path:
    """A `selector=rollout` run on task 1, init 0-9 beside UNGUARDED: every guarded success was predicted (at the
    step it ended, or one step later where `held` is False for the first of them)."""
    path = sample_run(directory, "rollout", 4, guarded, privileged=True)
    from harness.results.records import read_records

    records = read_records(path / "records.jsonl")
    first = True
    out = []
    for rec in records:
        if rec.arm == "guarded":
            report = dict(rec.guard_report)
            prediction = None
            if rec.success:
                prediction = {"at_step": 10, "candidate": 1, "success_step": rec.steps + (0 if held or not first
                                                                                           else 1)}
                first = False
            report["selector_report"] = {"simulations": 6 if rec.success else 48, "rollout_steps": 1000,
                                         "rollout_s": 40.0, "prediction": prediction, "plan_left_at": []}
            rec = dataclasses.replace(rec, guard_report=report)
        out.append(rec)
    m = json.loads((path / "manifest.json").read_text())
    m["protocol"]["guard_opts"]["rollouts"] = "48"
    return write_run(directory, out, m)


def test_the_rollout_ceiling_table_says_privileged_and_whether_each_prediction_held(tmp_path):
    ceiling = [True] * 8 + [False] * 2  # 4 won over UNGUARDED's 4/10, none lost
    rollout_run(tmp_path / "published" / "rollout-k4", ceiling)
    text = tables().rollout_ceiling(tmp_path / "published")
    line = row(text, "| 4 | 48 |")
    assert "8/10 = 80.0%" in line and "4/10 = 40.0%" in line and "4 / 0" in line and "| 8 of 8 |" in line
    assert "| 0.125 |" in line  # exact McNemar two-sided p of 4 / 0
    assert "| 14.4 |" in line  # simulations: (8 x 6 + 2 x 48) / 10
    assert "| 10.0 | 8 / 18 |" in line  # found at step 10; a success in each guarded success's decisions
    assert "privileged" in text
    broken = tables().rollout_ceiling(rollout_run(tmp_path / "broken" / "rollout-k4", ceiling, held=False).parent)
    assert "| 7 of 8 |" in row(broken, "| 4 | 48 |")
    # the paired table divides shares by the consequence ceiling where a group has one
    sample_run(tmp_path / "published" / "random-k4", "random", 4, UNGUARDED[:5] + [True] + [False] * 4)
    paired = tables().verifier_paired(tmp_path / "published")
    assert "+40.0 points" in paired and "+0.25" in row(paired, "random of K")  # (50 - 40) / (80 - 40)
