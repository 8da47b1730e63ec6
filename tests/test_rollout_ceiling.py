"""The consequence ceiling (`--guard sample --guard-opt selector=rollout`): the simulator's snapshot comes back
exactly, a simulated success is the episode's success, simulations leave a policy that nothing helps exactly as it
was, a stressed channel ends the commitment, and a run that claims to be unprivileged refuses it. Real simulator,
real plugins."""

from __future__ import annotations

import numpy as np
import pytest

from harness.results.records import read_records
from tests.conftest import run_cli

CAMERAS = ("agentview", "robot0_eye_in_hand")


def run_args(out, *extra: str, backbone: str = "scripted", task: int = 0, steps: int | None = None,
             selector: str = "rollout") -> list[str]:
    limit = [] if steps is None else ["--max-steps", str(steps)]
    return ["--suite", "spatial", "--tasks", str(task), "--episodes", "1", *limit, "--workers", "0", "--no-progress",
            "--backbone", backbone, "--out", str(out), "--guard", "sample", "--guard-opt", f"selector={selector}",
            *extra]


def pair(out):
    recs = {r.arm: r for r in read_records(out / "records.jsonl")}
    return recs["guarded"], recs["unguarded"]


def walk(env, actions):
    """Step `actions`, rendering both cameras every 5th step; what a policy would read, and the simulator state."""
    seen = []
    for i, action in enumerate(actions):
        frames = CAMERAS if i % 5 == 4 else ()
        env.step(action, frames=frames)
        obs = env.observation(i, frames, False)
        seen.append((obs.proprio.copy(), {k: v.copy() for k, v in obs.images.items()}, env.state()))
    return seen


def same(a, b) -> bool:
    return all(np.array_equal(x[0], y[0]) and np.array_equal(x[2], y[2]) and x[1].keys() == y[1].keys()
               and all(np.array_equal(x[1][k], y[1][k]) for k in x[1]) for x, y in zip(a, b, strict=True))


def test_a_snapshot_comes_back_exactly_and_restoring_the_physics_alone_does_not(spatial_suite):
    env = spatial_suite.make_env(1)
    env.prepare(cameras=CAMERAS, every_step=False)
    env.reset(spatial_suite.init_states(1)[0], 0)
    rng = np.random.default_rng(0)

    def actions(n):
        a = rng.uniform(-0.6, 0.6, (n, 7))
        a[:, 6] = np.where(rng.random(n) < 0.5, -1.0, 1.0)  # the gripper's command moves at a speed: state
        return a

    walk(env, actions(12))
    path, detour = actions(20), actions(25)
    snapshot = env.snapshot()
    reference = walk(env, path)
    env.restore(snapshot)
    walk(env, detour)
    env.restore(snapshot)
    assert same(walk(env, path), reference)  # out and back: bit for bit the path that never left
    env.restore(snapshot)
    assert same(walk(env, path), reference)  # one snapshot serves many restores

    # The check can fail: put back only the physics (qpos, qvel, time), as a reset to a state does.
    env.restore(snapshot)
    physics = env.state()
    walk(env, detour)
    env.raw_env().set_state(physics)
    env.raw_env().sim.forward()
    assert not same(walk(env, path), reference)
    env.close()


def test_a_simulated_success_is_the_episodes_success_and_costs_no_backbone_query(tmp_path):
    out = tmp_path / "clean"
    proc = run_cli(*run_args(out, "--guard-opt", "k=2", "--guard-opt", "proposal=perturb"))
    assert proc.returncode == 0, proc.stderr
    g, u = pair(out)
    assert u.success, "the scripted expert solves this scene: the test needs a success to predict"
    report = g.guard_report["selector_report"]
    # candidate 0 is simulated first, succeeds, and the episode then follows the simulated path to the step predicted
    assert report["prediction"] == {"at_step": 0, "candidate": 0, "success_step": u.steps}
    assert (g.success, g.steps, g.actions_digest) == (u.success, u.steps, u.actions_digest)
    assert report["simulations"] == 1 and report["rollout_steps"] == u.steps and report["plan_left_at"] == []
    assert g.backbone_queries == u.backbone_queries and report["rollout_calls"] > 0  # simulations are counted apart
    assert g.privileged and g.guard == "sample:rollout:k2:perturb:sigma0.1:privileged"
    assert {d["rollout"] for d in g.guard_report["decisions"][1:]} == {"committed"}

    # Under a stressed channel the delivered chunk leaves the simulated plan (the simulation continues on the clean
    # channel): the commitment ends there and the record says where.
    stressed = tmp_path / "stressed"
    proc = run_cli(*run_args(stressed, "--guard-opt", "k=2", "--guard-opt", "rollouts=2", "--stress", "action-noise",
                             "--severity", "3"))
    assert proc.returncode == 0, proc.stderr
    g, _ = pair(stressed)
    report = g.guard_report["selector_report"]
    assert report["plan_left_at"] and report["plan_left_at"][0] == g.guard_report["decisions"][1]["step"]
    assert report["simulations"] == 2 and report["prediction"] is None
    assert g.guard_report["decisions"][2]["rollout"] in ("found", "budget spent")


def test_simulations_leave_a_policy_they_cannot_help_exactly_as_it_was(tmp_path):
    out = tmp_path / "random"
    proc = run_cli(*run_args(out, "--guard-opt", "k=3", "--guard-opt", "sigma=0.3", "--guard-opt", "rollouts=4",
                             backbone="random", steps=24))
    assert proc.returncode == 0, proc.stderr
    g, u = pair(out)
    report = g.guard_report["selector_report"]
    assert not u.success and report["simulations"] == 4 and report["prediction"] is None
    decisions = g.guard_report["decisions"]
    assert decisions[0]["rollout"] == "none succeeds" and len(decisions[0]["simulated"]) == 3
    assert decisions[-1]["rollout"] == "budget spent"
    # no candidate succeeds, so candidate 0 runs at every query: four simulations later, the same actions
    assert g.actions_digest == u.actions_digest and g.backbone_queries == u.backbone_queries


def test_an_act_latent_comes_back_with_its_snapshot(tmp_path):
    pytest.importorskip("lerobot")
    from harness.interfaces.backbone import Observation
    from tests.lerobot_policies import CONTEXT, loaded, save_policy

    policy = loaded(save_policy(tmp_path / "act", "act"), latent="requery")
    rng = np.random.default_rng(2)
    obs = [Observation(images={c: rng.integers(0, 255, (256, 256, 3), dtype=np.uint8) for c in CAMERAS},
                       proprio=np.zeros(8), robot={}, step=step) for step in (0, 20, 20)]
    policy.reset("x", CONTEXT)
    policy.act(obs[0])
    snapshot = policy.snapshot()
    loop, requery = policy.act(obs[1]), policy.act(obs[2])  # step 20: the loop's zero latent, then a prior draw
    policy.restore(snapshot)
    np.testing.assert_array_equal(policy.act(obs[1]), loop)
    np.testing.assert_array_equal(policy.act(obs[2]), requery)
    # The check can fail: without the restore, step 20's loop query is a re-query (a prior draw, not the zero latent)
    assert not np.allclose(policy.act(obs[1]), loop)


def test_a_run_that_claims_to_be_unprivileged_refuses_the_rollout_ceiling(tmp_path):
    refused = tmp_path / "refused"
    proc = run_cli(*run_args(refused, backbone="zero", steps=8), "--require-unprivileged")
    assert proc.returncode == 2 and "guard sample:rollout:k4:perturb:sigma0.1:privileged is privileged" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not refused.exists()


def test_the_consequence_label_leaves_the_episode_as_it_was_and_lands_in_the_dump(tmp_path):
    from harness.plugins.sample.dump import read_episodes

    out = tmp_path / "labelled"
    proc = run_cli(*run_args(out, "--guard-opt", "k=3", "--guard-opt", "sigma=0.3", "--guard-opt", "label=rollout",
                             "--guard-opt", "rollouts=4", "--guard-opt", f"dump={out / 'data'}", backbone="random",
                             steps=24, selector="first"))
    assert proc.returncode == 0, proc.stderr
    g, u = pair(out)
    assert g.actions_digest == u.actions_digest and g.privileged  # labelling simulates, it does not act
    decisions = g.guard_report["decisions"]
    assert decisions[0]["consequence"] == [0, 0, 0] and decisions[1]["consequence"] == [0, None, None]
    assert "consequence" not in decisions[2] and g.guard_report["label_report"]["simulations"] == 4
    (episode,) = read_episodes(out / "data", [out / "records.jsonl"])
    assert episode["consequence"].shape == (3, 3)
    np.testing.assert_array_equal(episode["consequence"][:2], [[0, 0, 0], [0, np.nan, np.nan]])
    assert np.isnan(episode["consequence"][2]).all()
    refused = run_cli(*run_args(tmp_path / "twice", "--guard-opt", "label=rollout", backbone="zero", steps=8))
    assert refused.returncode == 2 and "simulate every candidate twice" in refused.stderr


def test_the_consequence_label_ranks_a_simulated_success_over_the_failures_and_nothing_else(tmp_path):
    from harness.errors import UsageError
    from harness.plugins.sample.dump import EpisodeDump
    from harness.plugins.sample.verifier_data import DumpSource, read_queries
    from harness.plugins.sample.verifier_train import preference_pairs

    rng = np.random.default_rng(0)
    images = {cam: rng.integers(0, 255, (128, 128, 3), dtype=np.uint8) for cam in CAMERAS}
    for e in range(2):
        dump = EpisodeDump({"task_id": 1, "scene": f"f{e}@0", "arm": "guarded", "k": 3}, "put the bowl on the plate")
        labels = [np.array([0.0, 1.0, 0.0]), np.array([0.0, np.nan, np.nan]), None]  # simulated, budget spent, none
        for q, consequence in enumerate(labels):
            dump.add(images=images, proprio=np.zeros(8), step=10 * q, candidates=rng.normal(0, 0.3, (3, 10, 7)),
                     chosen=0, expert=None, distance=None, consequence=consequence)
        dump.write(tmp_path / "dump")
    data, stats, _ = read_queries([DumpSource(tmp_path / "dump", ())], "consequence")
    assert len(data) == 4 and stats["queries_without_label"] == 2 and stats["label"] == "consequence"
    pairs = preference_pairs(data.distances, data.valid)
    first = [i for i in range(len(data)) if data.valid[i].all()]
    assert len(first) == 2
    for i in first:  # the success beats each failure; the two failures are a tie
        assert pairs[i].sum() == 2 and pairs[i, 1, 0] and pairs[i, 1, 2] and not pairs[i, 0, 2]
    assert not pairs[[i for i in range(len(data)) if i not in first]].any()  # one simulated candidate: no pair
    with pytest.raises(UsageError, match="label=expert"):
        read_queries([DumpSource(tmp_path / "dump", ())], "expert")


def test_the_cards_chance_counts_every_candidate_that_ties_for_best():
    from harness.plugins.sample.verifier_train import Queries, ranking_metrics

    n, k = 2, 4
    distances = np.array([[0.0, 1.0, 0.0, 1.0], [1.0, 1.0, 0.0, 1.0]])  # two successes of four; one of four
    q = Queries(np.zeros((n, 2, 8, 8, 3), np.uint8), np.zeros((n, 8), np.float32), ["x"] * n,
                np.zeros((n, k, 2, 7), np.float32), distances, np.ones((n, k), bool), np.full(n, np.nan), ["a", "b"])
    scores = np.array([[0.0, 1.0, 0.5, 0.2], [0.0, 0.1, 0.9, 0.2]])  # picks a failure, then the success
    m = ranking_metrics(scores, q)
    assert m["top1_chance"] == pytest.approx((2 / 4 + 1 / 4) / 2) and m["top1_accuracy"] == pytest.approx(0.5)
