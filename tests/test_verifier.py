"""The learned verifier: it learns which candidate the scene calls for, its model file says what it is and is refused
where it does not fit, training repeats bit for bit, and it plugs into the sample guard as `selector=verifier`.

The generated set: the agentview frame holds a coloured patch in one of four quadrants, and the quadrant says which
way the arm must move (the expert's chunk). Of K candidates, one moves that way (planted good, at a random index);
the others move the other ways. Nothing but the image tells them apart, so a verifier that ranks the planted one
first on held-out scenes has learned to read the scene.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.interfaces.backbone import CAMERAS
from harness.errors import UsageError
from harness.plugins.sample.selectors import SELECTORS, QueryContext, SelectorOptions
from harness.plugins.sample.verifier_model import InputSpec, build_network, load_verifier, save_verifier, weights_digest
from harness.plugins.sample.verifier_train import Queries, TrainConfig, train_verifier
from tests.conftest import run_cli

DIRECTIONS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
SIZE, K, T = 32, 4, 4
SPEC = InputSpec(image_size=SIZE, cameras=CAMERAS, proprio_dim=8, chunk_len=T)
INSTRUCTIONS = ("pick up the black bowl and place it on the plate", "put the bowl on the plate")


def scenes(episodes: int, per_episode: int, seed: int, size: int = SIZE) -> tuple[Queries, np.ndarray]:
    """(queries, index of the planted good candidate at each). Success of an episode follows the patch colour."""
    rng = np.random.default_rng(seed)
    n = episodes * per_episode
    images = rng.integers(90, 140, size=(n, len(CAMERAS), SIZE, SIZE, 3)).astype(np.uint8)
    candidates = np.zeros((n, K, T, 7), np.float32)
    distances = np.zeros((n, K))
    success = np.zeros(n)
    good = np.zeros(n, dtype=int)
    patch = SIZE // 4
    for e in range(episodes):
        red = rng.random() < 0.5
        for j in range(per_episode):
            i = e * per_episode + j
            quadrant = int(rng.integers(4))
            r0 = (quadrant // 2) * SIZE // 2 + rng.integers(0, SIZE // 2 - patch)
            c0 = (quadrant % 2) * SIZE // 2 + rng.integers(0, SIZE // 2 - patch)
            images[i, 0, r0:r0 + patch, c0:c0 + patch] = (220, 30, 30) if red else (30, 30, 220)
            expert = np.zeros((T, 7))
            expert[:, :2] = 0.5 * DIRECTIONS[quadrant]
            expert[:, 6] = -1
            order = rng.permutation(4)
            good[i] = int(np.flatnonzero(order == quadrant)[0])
            for c, d in enumerate(order):
                candidates[i, c] = expert + rng.normal(0, 0.05, (T, 7))
                candidates[i, c, :, :2] = 0.5 * DIRECTIONS[d] + rng.normal(0, 0.05, (T, 2))
                distances[i, c] = np.linalg.norm(candidates[i, c] - expert, axis=1).mean()
            success[i] = float(red)
    if size != SIZE:  # the same scene at a higher resolution: block-upsampled, so resize_frame gives it back exactly
        images = images.repeat(size // SIZE, axis=2).repeat(size // SIZE, axis=3)
    proprio = rng.normal(0, 1, (n, 8)).astype(np.float32)
    instructions = [INSTRUCTIONS[int(rng.integers(2))] for _ in range(n)]
    q = Queries(images, proprio, instructions, candidates, distances, np.ones((n, K), bool), success,
                [f"s{seed}e{e}" for e in range(episodes) for _ in range(per_episode)])
    return q, good


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    data, _ = scenes(40, 8, seed=0)
    result = train_verifier(data, SPEC, TrainConfig(epochs=20, seed=0))
    path = tmp_path_factory.mktemp("verifier") / "verifier.pt"
    meta = save_verifier(path, result.net, SPEC, width=64, data_digest="0" * 64, rounds=1, card=result.card)
    return result, path, meta


def picks_planted(model, seed: int) -> float:
    """Share of fresh scenes (full-size frames, as the guard has them) where the selector picks the planted one."""
    q, good = scenes(12, 5, seed=seed, size=2 * SIZE)
    from harness.plugins.sample.verifier import VerifierSelector

    selector = VerifierSelector(model)
    hits = 0
    for i in range(len(q)):
        ctx = QueryContext(images={cam: q.images[i, c] for c, cam in enumerate(CAMERAS)}, proprio=q.proprio[i],
                           instruction=q.instructions[i], step=8 * i)
        hits += selector.choose(ctx, q.candidates[i].astype(np.float64), np.random.default_rng(0), None) == good[i]
    return hits / len(q)


def test_a_trained_verifier_ranks_the_planted_candidate_first_on_held_out_scenes(trained):
    result, path, _ = trained
    held = result.card["heldout"]
    # held-out episodes of the training data: chance is 0.5 pairwise and 1/4 for the pick
    assert held["top1_chance"] == pytest.approx(0.25)
    assert held["pairwise_accuracy"] > 0.7 and held["top1_accuracy"] > 0.55, held
    assert held["distance_to_expert"]["verifier_pick"] < 0.7 * held["distance_to_expert"]["random_candidate"]
    # the value head reads the patch colour: far better than the base rate
    value = held["value"]
    assert value["auc_failure"] > 0.8 and value["brier_failure"] < value["brier_base_rate"], value
    # fresh scenes through the selector, at the guard's resolution (resized as the dump was)
    assert picks_planted(load_verifier(path), seed=99) > 0.55


def test_the_same_check_fails_for_an_untrained_verifier(trained, tmp_path):
    _, _, meta = trained
    import torch

    torch.manual_seed(0)
    net = build_network(SPEC)
    path = tmp_path / "untrained.pt"
    save_verifier(path, net, SPEC, width=64, data_digest="0" * 64, rounds=0, card=meta["card"])
    assert picks_planted(load_verifier(path), seed=99) < 0.45


def test_the_model_file_round_trips_and_declares_what_it_is(trained):
    result, path, meta = trained
    loaded = load_verifier(path, cameras=CAMERAS, proprio_dim=8, chunk_len=T)
    assert loaded.meta["role"] == "verifier" and loaded.meta["inputs"] == SPEC.as_dict()
    assert loaded.meta["weights_digest"] == weights_digest(result.net.state_dict()) == meta["weights_digest"]
    assert {"data_digest", "rounds", "card"} <= set(loaded.meta)
    q, _ = scenes(2, 2, seed=5)
    images = {cam: q.images[0, c] for c, cam in enumerate(CAMERAS)}
    scores = loaded.score(images, q.proprio[0], q.instructions[0], q.candidates[0])
    assert scores.shape == (K,) and abs(scores.mean()) < 1e-9  # centered by the query
    assert 0.0 <= loaded.success_probability(images, q.proprio[0], q.instructions[0]) <= 1.0


def _rewrite(path, out, **changes):
    import torch

    blob = torch.load(path, weights_only=True)
    meta = json.loads(blob["meta"])
    for key, value in changes.items():
        if key == "state":
            blob["state"] = value(blob["state"])
        else:
            meta[key] = value
    blob["meta"] = json.dumps(meta)
    torch.save(blob, out)
    return out


def test_a_file_that_is_not_this_verifier_is_refused_in_one_line(trained, tmp_path):
    _, path, _ = trained
    cases = {
        "its role is 'failure-predictor'": _rewrite(path, tmp_path / "role.pt", role="failure-predictor"),
        "bad input spec": _rewrite(path, tmp_path / "spec.pt", inputs={"image_size": 32}),
        "weights do not fit": _rewrite(path, tmp_path / "shape.pt",
                                       inputs={**SPEC.as_dict(), "chunk_len": 2 * T}),
        "digest differs": _rewrite(path, tmp_path / "tamper.pt",
                                   state=lambda s: {**s, "words.bias": s["words.bias"] + 1}),
        "not a model file": tmp_path / "garbage.pt",
        "no such file": tmp_path / "missing.pt",
    }
    (tmp_path / "garbage.pt").write_bytes(b"{not a model}")
    for phrase, bad in cases.items():
        with pytest.raises(UsageError) as err:
            load_verifier(bad)
        assert phrase in str(err.value) and "\n" not in str(err.value), str(err.value)
    # right file, wrong setup: the caller's inputs differ from the declared ones
    for expect, phrase in (({"cameras": ("agentview",)}, "cameras"), ({"chunk_len": 8}, "chunk_len 8"),
                           ({"proprio_dim": 9}, "proprio_dim 9")):
        with pytest.raises(UsageError, match=f"inputs do not match: {phrase}"):
            load_verifier(path, **expect)


def test_training_is_deterministic():
    data, _ = scenes(6, 4, seed=3)
    cfg = TrainConfig(epochs=2, seed=7, width=16)
    digests = [weights_digest(train_verifier(data, SPEC, c).net.state_dict())
               for c in (cfg, cfg, TrainConfig(epochs=2, seed=8, width=16))]
    assert digests[0] == digests[1] != digests[2]


def test_the_verifier_selector_loads_through_the_registry(trained):
    _, path, _ = trained
    entry = SELECTORS["verifier"]
    assert entry.privileged is False
    entry.check(SelectorOptions(path=str(path)))
    selector = entry.make(SelectorOptions(path=str(path)))
    assert (selector.name, selector.privileged, selector.needs_images) == ("verifier", False, True)
    with pytest.raises(UsageError, match="path=MODEL"):
        entry.check(SelectorOptions(path=""))


def test_a_real_guarded_run_dumps_queries_the_verifier_trains_on_and_then_selects_with(tmp_path):
    run, model = tmp_path / "r0.run", tmp_path / "verifier.pt"
    common = ("--suite", "spatial", "--tasks", "0", "--max-steps", "24", "--workers", "1", "--no-progress",
              "--only-arm", "guarded", "--guard", "sample", "--guard-opt", "k=4", "--guard-opt", "label=expert")
    proc = run_cli(*common, "--init", "fresh:2@0", "--guard-opt", f"dump={run / 'dump'}", "--out", str(run))
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("verifier", "train", "--data", str(run / "dump"), "--out", str(model), "--epochs", "1",
                   "--heldout", "0.5")
    assert proc.returncode == 0, proc.stderr
    meta = load_verifier(model).meta
    card = json.loads(model.with_suffix(".card.json").read_text())
    assert card["weights_digest"] == meta["weights_digest"] and "| pairwise accuracy" in \
        model.with_suffix(".card.md").read_text()
    assert card["card"]["data"]["files"] == 2 and card["card"]["data"]["episodes_without_outcome"] == 0
    # the card says what the data were: the condition comes from the records (the dumping guard does not know it)
    assert "Trained on: conditions none; proposals perturb; K 4; executed by first; label expert." in \
        model.with_suffix(".card.md").read_text()
    assert meta["inputs"]["image_size"] == 64 and meta["inputs"]["chunk_len"] == 8
    _check_the_dump_reader(run / "dump", tmp_path)
    # the model drives the guard (not privileged: no expert label in this run)
    proc = run_cli(*common[:-2], "--init", "fresh:1@1", "--guard-opt", "selector=verifier",
                   "--guard-opt", f"path={model}", "--out", str(tmp_path / "r1.run"))
    assert proc.returncode == 0, proc.stderr
    from harness.results.records import read_records

    (rec,) = read_records(tmp_path / "r1.run" / "records.jsonl")
    assert rec.error is None and rec.guard == "sample:verifier:k4:perturb:sigma0.1"
    assert rec.guard_report["queries_reviewed"] == 3
    # each query shows the verifier's scores of its K candidates, and the chosen one scores highest
    for d in rec.guard_report["decisions"]:
        assert len(d["scores"]) == 4 and d["scores"][d["chosen"]] == max(d["scores"])
    # the manifest names the model file by its sha256, so the result names the exact model it depends on
    import hashlib

    files = json.loads((tmp_path / "r1.run" / "manifest.json").read_text())["guard"]["files"]
    assert files["verifier"]["sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert files["verifier"]["weights_digest"] == meta["weights_digest"]
    # a bad model path is refused before anything is written
    proc = run_cli(*common[:-2], "--init", "fresh:1@1", "--guard-opt", "selector=verifier",
                   "--guard-opt", f"path={model.with_suffix('.card.json')}", "--out", str(tmp_path / "bad.run"))
    assert proc.returncode == 2 and "not a model file" in proc.stderr and not (tmp_path / "bad.run").exists()


def _check_the_dump_reader(dump, tmp_path):
    """The same episodes give the same data whatever folders hold them and in what order; a folder named twice, and
    a dump without expert labels, are refused."""
    import shutil

    from harness.plugins.sample.verifier_data import DumpSource, read_queries

    files = sorted(dump.glob("*.npz"))
    a, b = tmp_path / "a", tmp_path / "b"
    for folder, part in ((a, files[:1]), (b, files[1:])):
        folder.mkdir()
        for f in part:
            shutil.copy(f, folder / f.name)
    records = (dump.parent / "records.jsonl",)
    one, digest = read_queries([DumpSource(dump, records)])[0::2]
    for order in ([a, b], [b, a]):
        again, digest_again = read_queries([DumpSource(f, records) for f in order])[0::2]
        assert digest_again == digest and np.array_equal(again.candidates, one.candidates)
        assert again.episodes == one.episodes and np.array_equal(again.success, one.success)
    with pytest.raises(UsageError, match="given twice"):
        read_queries([DumpSource(dump, records), DumpSource(a, records)])
    unlabelled = tmp_path / "unlabelled"
    unlabelled.mkdir()
    with np.load(files[0]) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(unlabelled / files[0].name, **{**arrays, "expert_ok": np.zeros_like(arrays["expert_ok"])})
    with pytest.raises(UsageError, match="label=expert"):
        read_queries([DumpSource(unlabelled, records)])


def test_training_and_the_rest_loop_refuse_bad_input_in_one_line(tmp_path):
    import subprocess

    from tests.conftest import REPO

    proc = run_cli("verifier", "train", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "v.pt"))
    assert proc.returncode == 2 and "not a folder" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    (tmp_path / "empty").mkdir()
    proc = run_cli("verifier", "train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "v.pt"))
    assert proc.returncode == 2 and "no dumped episodes" in proc.stderr
    # the loop trains on fresh placements only: an official init range is refused before any round runs
    out = tmp_path / "rest"
    done = subprocess.run(["bash", str(REPO / "scripts" / "verifier_rest.sh"), str(out), "--suite", "spatial",
                           "--init", "0-9"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "verifier_rest.sh: --init is set by the loop (fresh placements, round seeds, the sample guard); drop it"]
    assert not (out / "round-0.run").exists()


def test_the_rest_loop_labels_by_consequence_when_asked(tmp_path):
    import os
    import subprocess

    from harness.plugins.sample.dump import read_episodes
    from tests.conftest import REPO

    out = tmp_path / "rest"
    env = dict(os.environ, LABEL="consequence", ROLLOUTS="2", ROUNDS="1", FRESH="2", K="2", MAX_STEPS="16",
               FIRST="random", RCRM_HARNESS=str(REPO / ".venv" / "bin" / "rcrm-harness"))
    done = subprocess.run(["bash", str(REPO / "scripts" / "verifier_rest.sh"), str(out), "--suite", "spatial",
                           "--tasks", "0", "--backbone", "random"], capture_output=True, text=True, timeout=600,
                          env=env)
    episodes = read_episodes(out / "round-0.run" / "dump", [out / "round-0.run" / "records.jsonl"])
    assert len(episodes) == 2 and all(e["meta"]["selector"] == "random" for e in episodes)
    assert all(np.array_equal(e["consequence"][0], [0, 0]) for e in episodes)  # simulated: nothing succeeds in 16
    # training read the consequence label: it found labels, and no pair among outcomes that all failed
    assert done.returncode == 1 and "no preference pairs" in done.stderr and "same simulated outcome" in done.stderr
    bad = subprocess.run(["bash", str(REPO / "scripts" / "verifier_rest.sh"), str(tmp_path / "bad")],
                         capture_output=True, text=True, timeout=60, env=dict(env, LABEL="distance"))
    assert bad.returncode == 2 and bad.stderr.strip() == "verifier_rest.sh: LABEL=distance: choose expert or consequence"
