"""The sample-and-verify guard (`--guard sample`): proposals reproducible and paired, the identity selector equal to
the unguarded arm, the random control, the privileged expert selector (its ceiling machinery, its records, and the
runs that refuse it), ACT's latent from its prior, and the verifier's training data. Real simulator, real plugins."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.interfaces.backbone import EpisodeContext
from harness.plugins.sample.dump import read_episodes
from harness.plugins.sample.proposals import majority_gripper, propose, spread
from harness.plugins.sample.selectors import ExpertSelector, QueryContext, chunk_distances
from harness.results.records import read_records
from tests.conftest import REPO, run_cli

CONTEXT = EpisodeContext("libero_spatial", 0, "t0", 0, 0, "guarded", 40)


def short(out, *extra: str, steps: int = 40, episodes: int = 1, backbone: str = "scripted") -> list[str]:
    return ["--suite", "spatial", "--tasks", "0", "--episodes", str(episodes), "--max-steps", str(steps),
            "--workers", "0", "--no-progress", "--backbone", backbone, "--out", str(out), "--guard", "sample", *extra]


def arms(out) -> dict[str, list]:
    recs = read_records(out / "records.jsonl")
    return {arm: sorted((r for r in recs if r.arm == arm), key=lambda r: r.init_index) for arm in ("guarded", "unguarded")}


def opts(**values) -> list[str]:
    return [a for key, value in values.items() for a in ("--guard-opt", f"{key}={value}")]


def chunk(seed: int = 0, length: int = 8) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c = np.zeros((length, 7))
    c[:, :6] = rng.uniform(-0.5, 0.5, size=(length, 6))
    c[:, 6] = np.where(np.arange(length) < length // 2, -1.0, 1.0)
    return c


def no_requery():
    raise AssertionError("a perturbation proposal must not call the backbone")


# -- proposals ---------------------------------------------------------------------------------------------------------
def test_perturbations_are_keyed_and_their_spread_grows_with_sigma():
    base = chunk()
    a = propose(base, no_requery, kind="perturb", k=6, sigma=0.05, samples=1, context=CONTEXT, step=8)
    again = propose(base, no_requery, kind="perturb", k=6, sigma=0.05, samples=1, context=CONTEXT, step=8)
    np.testing.assert_array_equal(a, again)  # the same key gives the same candidates
    np.testing.assert_array_equal(a[0], base)  # candidate 0 is the delivered chunk
    np.testing.assert_array_equal(a[:, :, 6], np.broadcast_to(base[:, 6], (6, 8)))  # the gripper is not perturbed
    other_step = propose(base, no_requery, kind="perturb", k=6, sigma=0.05, samples=1, context=CONTEXT, step=16)
    other_scene = propose(base, no_requery, kind="perturb", k=6, sigma=0.05, samples=1,
                          context=EpisodeContext("libero_spatial", 0, "t0", 1, 0, "guarded", 40), step=8)
    assert not np.allclose(a[1:], other_step[1:]) and not np.allclose(a[1:], other_scene[1:])
    spreads = [spread(propose(base, no_requery, kind="perturb", k=6, sigma=s, samples=1, context=CONTEXT,
                              step=8))["pairwise"] for s in (0.01, 0.05, 0.2)]
    assert spreads[0] < spreads[1] < spreads[2]
    assert spread(a[:1])["pairwise"] == 0.0


def test_a_shift_moves_the_whole_chunk_by_one_keyed_offset():
    base = chunk()
    a = propose(base, no_requery, kind="shift", k=5, sigma=0.1, samples=1, context=CONTEXT, step=8)
    np.testing.assert_array_equal(a, propose(base, no_requery, kind="shift", k=5, sigma=0.1, samples=1,
                                             context=CONTEXT, step=8))
    np.testing.assert_array_equal(a[0], base)
    offsets = a[1:, :, :6] - base[None, :, :6]
    np.testing.assert_allclose(offsets, np.broadcast_to(offsets[:, :1], offsets.shape))  # one offset a chunk
    assert np.abs(offsets).max() > 0.01 and np.array_equal(a[:, :, 6], np.broadcast_to(base[:, 6], (5, 8)))
    step_noise = propose(base, no_requery, kind="perturb", k=5, sigma=0.1, samples=1, context=CONTEXT, step=8)
    assert not np.allclose(step_noise[1:, 0], a[1:, 0])  # its own draws, not the per-step noise's first step


def test_mix_perturbs_around_the_policy_samples_with_their_majority_gripper():
    samples = [chunk(0), chunk(1), chunk(2)]
    samples[1][:, 6] = 1.0  # two of three say closed at the early steps where chunk 0 says open
    samples[2][:, 6] = 1.0
    calls = iter(samples[1:])
    c = propose(samples[0], lambda: next(calls), kind="mix", k=5, sigma=0.1, samples=3, context=CONTEXT, step=0)
    assert c.shape == (5, 8, 7)
    for i in range(3):
        np.testing.assert_array_equal(c[i], samples[i])
    np.testing.assert_array_equal(c[3:, :, 6], np.ones((2, 8)))
    np.testing.assert_array_equal(majority_gripper(samples[:1]), samples[0][:, 6])
    center = np.mean(samples, axis=0)[:, :6]
    assert np.abs(c[3:, :, :6] - center).max() < 0.6  # around the samples' mean, not around chunk 0 alone



def test_mix_at_sigma_zero_adds_the_vote_of_the_policy_chunks_and_nothing_else():
    samples = [chunk(0), chunk(1), chunk(2)]
    samples[1][:, 6] = 1.0
    samples[2][:, 6] = 1.0
    calls = iter(samples[1:])
    c = propose(samples[0], lambda: next(calls), kind="mix", k=4, sigma=0.0, samples=3, context=CONTEXT, step=0)
    np.testing.assert_allclose(c[3, :, :6], np.clip(np.mean(samples, axis=0)[:, :6], -1, 1))
    np.testing.assert_array_equal(c[3, :, 6], np.ones(8))
    from harness.errors import UsageError
    from harness.plugins.sample.guard import SampleGuard, SampleParams

    SampleGuard.check_params(SampleParams(k=4, proposal="mix", samples=3, sigma=0.0), None)  # one vote: accepted
    for k, n in ((6, 3), (2, 1)):  # copies of the vote; the "mean" of one chunk is that chunk
        with pytest.raises(UsageError, match="give samples >= 2 and k = samples \\+ 1"):
            SampleGuard.check_params(SampleParams(k=k, proposal="mix", samples=n, sigma=0.0), None)
    with pytest.raises(UsageError, match="give sigma > 0"):
        SampleGuard.check_params(SampleParams(k=4, proposal="perturb", sigma=0.0), None)

# -- the identity selector, the random control: paired and reproducible; the verifier's training data -----------------
def test_first_is_the_unguarded_arm_and_random_differs_reproducibly_with_its_training_data(tmp_path):
    runs = {}
    for name, selector in (("first", "first"), ("random", "random"), ("random2", "random")):
        out = tmp_path / name
        # a dump makes the guard render both cameras in its arm only: that must not change the simulation either
        extra = opts(dump=tmp_path / name / "data") + (opts(label="expert") if selector == "random" else [])
        proc = run_cli(*short(out, *opts(k=4, proposal="perturb", sigma=0.3, selector=selector), *extra, steps=24))
        assert proc.returncode == 0, proc.stderr
        runs[name] = arms(out)
    (g,), (u,) = runs["first"]["guarded"], runs["first"]["unguarded"]
    # A/A: the identity verifier changes nothing, and perturbations are not backbone calls
    assert (g.success, g.steps, g.actions_digest, g.backbone_queries) == \
        (u.success, u.steps, u.actions_digest, u.backbone_queries)
    assert g.guard_report["interventions"] == 0 and g.guard_report["mean_spread"] > 0
    assert g.guard == "sample:first:k4:perturb:sigma0.3" and not g.guard_report["privileged"]
    (rand,), (again,) = runs["random"]["guarded"], runs["random2"]["guarded"]
    assert rand.actions_digest == again.actions_digest  # the same command gives the same records
    assert rand.guard_report["decisions"] == again.guard_report["decisions"]
    assert rand.guard_report["dump"] == again.guard_report["dump"]  # named by content: the same data
    assert rand.guard_report["interventions"] > 0 and rand.actions_digest != g.actions_digest
    # the same candidates at the first query whatever the selector (keyed draws); the unguarded arms agree
    assert rand.guard_report["decisions"][0]["spread"] == g.guard_report["decisions"][0]["spread"]
    assert runs["random"]["unguarded"][0].actions_digest == u.actions_digest

    (episode,) = read_episodes(tmp_path / "random" / "data", [tmp_path / "random" / "records.jsonl"])
    assert episode["file"] == rand.guard_report["dump"] and episode["success"] is False and episode["steps"] == 24
    decisions = rand.guard_report["decisions"]
    assert len(decisions) == 3 and episode["candidates"].shape == (3, 4, 8, 7)
    assert episode["agentview"].shape == (3, 64, 64, 3) and episode["has_images"].all()
    assert episode["agentview"].std() > 0 and episode["robot0_eye_in_hand"].std() > 0  # rendered, not blank
    assert episode["proprio"].shape == (3, 8) and list(episode["step"]) == [0, 8, 16]
    assert list(episode["chosen"]) == [d["chosen"] for d in decisions]
    assert episode["expert_ok"].all() and episode["meta"]["label"] == "expert" and rand.privileged
    for i in range(3):
        np.testing.assert_allclose(episode["distance"][i], chunk_distances(episode["candidates"][i],
                                                                           episode["expert"][i]))
        assert decisions[i]["action_error"] == round(float(episode["distance"][i][decisions[i]["chosen"]]), 5)
    assert episode["instruction"] == rand.instruction
    (unlabelled,) = read_episodes(tmp_path / "first" / "data")
    assert not unlabelled["expert_ok"].any() and np.isnan(unlabelled["distance"]).all()
    assert unlabelled["success"] is None  # no records given to join


# -- the privileged ceiling ------------------------------------------------------------------------------------------------
def test_the_expert_selector_picks_the_planted_expert_chunk(spatial_suite):
    from harness.plugins.sample.expert import ExpertLabeller

    env = spatial_suite.make_env(0)
    try:
        env.prepare(cameras=(), every_step=False)
        env.reset(spatial_suite.init_states(0)[0], 0)
        for _ in range(10):
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]), frames=())
        obs = env.observation(0, (), True)
        labeller = ExpertLabeller()
        labeller.reset("pick up the black bowl", CONTEXT)
        expert = labeller.label(obs, 8)
        assert expert is not None and expert.shape == (8, 7)
        assert labeller.label(obs, 8) is expert  # asked twice at one step, it plans once
        planted = propose(chunk(3), no_requery, kind="perturb", k=5, sigma=0.2, samples=1, context=CONTEXT, step=0)
        planted[3] = expert
        ctx = QueryContext(images={}, proprio=obs.proprio, instruction="", step=0)
        assert ExpertSelector(labeller).choose(ctx, planted, np.random.default_rng(0), obs) == 3
        assert chunk_distances(planted, expert)[3] == 0.0
        # without the simulator view the expert cannot plan: the selector says candidate 0 and the labeller why
        blind = ExpertLabeller()
        blind.reset("", CONTEXT)
        assert ExpertSelector(blind).choose(ctx, planted, np.random.default_rng(0), obs.replace(privileged=None)) == 0
        assert "privileged" in blind.last_error
    finally:
        env.close()


def test_the_expert_labels_from_a_grasp_it_did_not_make(spatial_suite):
    """A policy that grasped the bowl on its own: the labeller's expert, which never closed the hand, must carry on
    from the grasp (lift, hand closed), not open the hand to grasp again."""
    from harness.plugins.sample.expert import ExpertLabeller
    from harness.plugins.scripted.backbone import Scripted, ScriptedParams

    env = spatial_suite.make_env(0)
    try:
        env.prepare(cameras=(), every_step=False)
        env.reset(spatial_suite.init_states(0)[0], 0)
        driver = Scripted(ScriptedParams(chunk_size=1))  # stands in for a policy: it makes the grasp
        driver.reset("pick up the black bowl", CONTEXT)
        for step in range(400):
            obs = env.observation(step, (), True)
            if (driver.episode_report() or {}).get("phase") == "lift":
                break
            env.step(driver.act(obs)[0], frames=())
        else:
            raise AssertionError("the driving expert never reached its lift")
        labeller = ExpertLabeller()  # fresh: it saw none of the grasp
        labeller.reset("pick up the black bowl", CONTEXT)
        label = labeller.label(obs, 8)
        assert label is not None and (label[:, 6] > 0).all(), label[:, 6]  # the hand stays closed
        assert labeller.status()["phase"] == "lift"
        # The expert's own episodes keep their behaviour (their published records): a plain expert from the same
        # state, which did not make the grasp either, still opens the hand to make its own.
        own = Scripted(ScriptedParams(chunk_size=1))
        own.reset("pick up the black bowl", CONTEXT)
        assert (own.plan(obs, 8)[:, 6] < 0).all()
    finally:
        env.close()


def test_the_expert_selector_is_privileged_over_a_camera_backbone_and_refused_where_a_run_says_unprivileged(tmp_path):
    # `zero` reads nothing of the simulator: the guard's expert gets the view through the guard's own flag
    out = tmp_path / "expert"
    proc = run_cli(*short(out, *opts(k=3, proposal="perturb", selector="expert"), steps=12, backbone="zero"))
    assert proc.returncode == 0, proc.stderr
    (g,), (u,) = arms(out)["guarded"], arms(out)["unguarded"]
    assert g.privileged and not u.privileged and g.guard.endswith(":privileged")
    assert g.guard_report["privileged"] is True and g.guard_report["expert_unplanned"] == 0
    decisions = g.guard_report["decisions"]
    assert len(decisions) == 12 and all(d["action_error"] == min(d["distances"]) for d in decisions)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["guard"]["privileged"] is True
    table = run_cli_script("ceiling_table.py", str(out))
    assert table.returncode == 0, table.stderr
    assert "| 0 | none | perturb | expert (privileged) | 3 | 0/1" in table.stdout
    # the oracle's curve at the states the run visited: best of the first k candidates' distances
    best = {k: np.mean([min(d["distances"][:k]) for d in decisions]) for k in (1, 2, 3)}
    assert best[1] >= best[2] >= best[3] == pytest.approx(np.mean([d["action_error"] for d in decisions]), abs=1e-4)
    for k in (1, 2, 3):
        assert f"| 0 | none | perturb | 3 | {k} | {best[k]:.4f} | 12 |" in table.stdout

    refused = tmp_path / "refused"
    proc = run_cli(*short(refused, *opts(selector="expert"), steps=12, backbone="zero"), "--require-unprivileged")
    assert proc.returncode == 2 and "guard sample:expert:k4:perturb:sigma0.1:privileged is privileged" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not refused.exists()
    proc = run_cli(*short(refused, *opts(selector="first"), steps=12), "--require-unprivileged")
    assert proc.returncode == 2 and "backbone scripted is privileged" in proc.stderr and not refused.exists()
    proc = run_cli(*short(refused, *opts(selector="random"), steps=4, backbone="zero"), "--require-unprivileged")
    assert proc.returncode == 0, proc.stderr  # the gate says yes to a run that is what it claims
    assert not any(r.privileged for r in read_records(refused / "records.jsonl"))


def test_a_privileged_guard_over_a_camera_backbone_gets_the_simulator_and_the_backbone_does_not(tmp_path):
    out = tmp_path / "peek"
    proc = run_cli(*short(out, steps=16, backbone="test-blind")[:-2], "--guard", "test-peek-privileged",
                   "--plugin", "tests.probe_plugins", "--plugin", "tests.sample_probe_plugins")
    assert proc.returncode == 0, proc.stderr
    (g,), (u,) = arms(out)["guarded"], arms(out)["unguarded"]
    assert g.guard_report["reached_simulator"] == g.guard_report["looked"] > 0 and g.privileged and not u.privileged
    assert g.backbone_report == u.backbone_report == {"calls": 4, "saw_simulator": 0}


def run_cli_script(name: str, *args: str):
    import subprocess
    import sys

    return subprocess.run([sys.executable, str(REPO / "scripts" / name), *args], capture_output=True, text=True,
                          timeout=300, cwd=str(REPO))


# -- ACT's latent from its prior ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def act_folder(tmp_path_factory):
    pytest.importorskip("lerobot")
    from tests.lerobot_policies import save_policy

    return save_policy(tmp_path_factory.mktemp("act") / "act", "act")


def test_an_act_latent_from_the_prior_is_a_keyed_fresh_sample(act_folder, tmp_path):
    from harness.interfaces.backbone import Observation
    from tests.lerobot_policies import CONTEXT as LEROBOT_CONTEXT, loaded

    rng = np.random.default_rng(0)
    obs = Observation(images={c: rng.integers(0, 255, (256, 256, 3), dtype=np.uint8)
                              for c in ("agentview", "robot0_eye_in_hand")}, proprio=np.zeros(8), robot={}, step=0)
    zero = loaded(act_folder)
    zero.reset("x", LEROBOT_CONTEXT)
    prior = loaded(act_folder, latent="prior")
    assert prior.stochastic and not zero.stochastic and prior.describe()["latent"] == "prior"
    prior.reset("x", LEROBOT_CONTEXT)
    first, second = prior.act(obs), prior.act(obs)
    prior.reset("x", LEROBOT_CONTEXT)
    np.testing.assert_array_equal(prior.act(obs), first)  # keyed: the same episode draws the same latents
    assert not np.allclose(first, second) and not np.allclose(first, zero.act(obs))

    # paired through a real episode: the loop's chunk draws the first latent in both arms, so with the identity
    # selector the arms execute the same actions while each re-query is a fresh backbone call
    out = tmp_path / "latent"
    proc = run_cli(*short(out, *opts(k=3, proposal="policy", selector="first"), steps=30, backbone="lerobot"),
                   "--backbone-opt", f"path={act_folder}", "--backbone-opt", "device=cpu",
                   "--backbone-opt", "latent=prior")
    assert proc.returncode == 0, proc.stderr
    (g,), (u,) = arms(out)["guarded"], arms(out)["unguarded"]
    assert g.actions_digest == u.actions_digest and g.backbone_queries == 3 * u.backbone_queries == 6
    assert g.guard_report["mean_spread"] > 0 and not g.privileged


def test_latent_requery_keeps_the_official_chunk_and_samples_only_the_guards_requeries(act_folder):
    from harness.interfaces.backbone import Observation
    from tests.lerobot_policies import CONTEXT as LEROBOT_CONTEXT, loaded

    rng = np.random.default_rng(1)
    obs = Observation(images={c: rng.integers(0, 255, (256, 256, 3), dtype=np.uint8)
                              for c in ("agentview", "robot0_eye_in_hand")}, proprio=np.zeros(8), robot={}, step=0)
    zero, prior, requery = loaded(act_folder), loaded(act_folder, latent="prior"), loaded(act_folder, latent="requery")
    for b in (zero, prior, requery):
        b.reset("x", LEROBOT_CONTEXT)
    assert requery.stochastic and requery.describe()["latent"] == "requery"
    official, own = zero.act(obs), requery.act(obs)
    np.testing.assert_array_equal(own, official)  # the loop's query: lerobot's zero latent
    prior.act(obs)
    np.testing.assert_array_equal(requery.act(obs), prior.act(obs))  # a re-query: the prior's keyed draw
    assert not np.allclose(requery.act(obs), official)


def test_a_latent_from_the_prior_is_refused_for_a_policy_without_one(tmp_path):
    pytest.importorskip("lerobot")
    from tests.lerobot_policies import save_policy

    folder = save_policy(tmp_path / "diffusion", "diffusion")
    proc = run_cli("--suite", "spatial", "--tasks", "0", "--episodes", "1", "--backbone", "lerobot",
                   "--backbone-opt", f"path={folder}", "--backbone-opt", "latent=prior", "--out", str(tmp_path / "r"))
    assert proc.returncode == 2 and "latent=prior: a diffusion policy has no ACT latent" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_a_guard_remeasured_on_reused_unguarded_records_describes_itself(tmp_path):
    """A privileged ceiling's unguarded arm seeds a random-of-K run: the reused run's manifest must describe the guard
    that ran its guarded arm (not privileged), and say which guard the seed described."""
    import subprocess
    import sys

    src, dst = tmp_path / "ceiling", tmp_path / "random"
    ceiling = opts(k=3, proposal="perturb", selector="expert")
    assert run_cli(*short(src, *ceiling, steps=12, backbone="zero")).returncode == 0
    assert json.loads((src / "manifest.json").read_text())["guard"]["privileged"] is True
    seed = subprocess.run([sys.executable, str(REPO / "scripts" / "guard_reuse_unguarded.py"), str(src), str(dst),
                           "k=3", "proposal=perturb", "selector=random"], capture_output=True, text=True)
    assert seed.returncode == 0, seed.stderr
    proc = run_cli(*short(dst, *opts(k=3, proposal="perturb", selector="random"), steps=12, backbone="zero"),
                   "--require-unprivileged", "--resume")
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((dst / "manifest.json").read_text())
    assert manifest["guard"]["privileged"] is False and manifest["guard"]["options"]["selector"] == "random"
    assert manifest["resumptions"][-1]["guard_before"]["privileged"] is True
    reused, remeasured = arms(src)["unguarded"], arms(dst)
    assert [r.actions_digest for r in remeasured["unguarded"]] == [r.actions_digest for r in reused]
    assert len(remeasured["guarded"]) == 1 and remeasured["guarded"][0].privileged is False
    # Published, its COMMAND rebuilds it in three steps: the reused run, the seeding, the resumed guarded arm.
    pub = subprocess.run([sys.executable, str(REPO / "scripts" / "publish_run.py"), str(dst), "random",
                          "--published", str(tmp_path / "published")], capture_output=True, text=True)
    assert pub.returncode == 0, pub.stderr
    steps = [line for line in (tmp_path / "published" / "random" / "COMMAND").read_text().splitlines()
             if not line.startswith("#")]
    assert len(steps) == 3 and "selector=expert" in steps[0] and steps[0].endswith("--out runs/ceiling")
    assert steps[1].endswith("runs/ceiling runs/random k=3 proposal=perturb selector=random")
    assert "selector=random" in steps[2] and "--resume" in steps[2] and steps[2].endswith("--out runs/random")
