"""Train the learned verifier on per-query data, and measure it on held-out episodes (its model card).

Labels. At each query the dump holds K candidate chunks and each one's distance to the expert's chunk from that
state. The candidates are ranked by that distance, and every pair of one query whose distances differ is a
preference (the nearer one preferred): the loss is Bradley-Terry's, -log sigmoid(s_near - s_far), which sees only
differences of scores within a query, so the query's own mean is subtracted before anything is compared, the seed
paper's centering of process labels by their context with the query as the context. A small penalty on each query's
mean score keeps the levels from drifting (they carry no meaning). The value head learns P(success) from the
context alone, on the episode's outcome.

Held-out data are whole episodes (the queries of one episode share its scene and outcome: splitting inside an
episode would leak them). Model card, on those episodes: the pairwise accuracy against the expert's ranking (chance
0.5), the share of queries where the verifier's pick is the expert's nearest candidate (chance 1/K), the mean
distance to the expert of the verifier's pick beside the first candidate's, a random one's and the nearest one's;
for the value head, AUC and Brier score of P(failure) beside the Brier score of the training base rate.

Deterministic: the same data and seed give the same weights (one thread, torch's deterministic algorithms, batches
drawn from a keyed generator), recorded as the weights' sha256 in the model file.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from harness.plugins.rcrm.rest.fitting import auc, brier
from harness.plugins.sample.verifier_model import InputSpec, bag_of_words, build_network
from harness.infra.rng import keyed_generator

# distances closer than this are a tie: no preference between the two candidates
TIE = 1e-6


@dataclass
class Queries:
    """Per-query training data, N queries of up to K candidates (`valid` masks padding)."""

    images: np.ndarray        # uint8 (N, cameras, S, S, 3)
    proprio: np.ndarray       # float32 (N, P)
    instructions: list[str]   # N
    candidates: np.ndarray    # float32 (N, K, T, 7)
    distances: np.ndarray     # float64 (N, K): each candidate's distance to the expert's chunk
    valid: np.ndarray         # bool (N, K)
    success: np.ndarray       # float (N,): the episode's outcome, 1 success, 0 failure, NaN unknown
    episodes: list[str]       # N: which episode each query is from

    def __len__(self) -> int:
        return len(self.episodes)

    def subset(self, idx: np.ndarray) -> "Queries":
        return Queries(self.images[idx], self.proprio[idx], [self.instructions[i] for i in idx],
                       self.candidates[idx], self.distances[idx], self.valid[idx], self.success[idx],
                       [self.episodes[i] for i in idx])


def concat(parts: list[Queries]) -> Queries:
    """One Queries from several (candidates padded to the largest K)."""
    k = max(p.candidates.shape[1] for p in parts)

    def pad(a: np.ndarray, fill: float | bool) -> np.ndarray:
        extra = k - a.shape[1]
        if not extra:
            return a
        shape = (a.shape[0], extra, *a.shape[2:])
        return np.concatenate([a, np.full(shape, fill, dtype=a.dtype)], axis=1)

    return Queries(np.concatenate([p.images for p in parts]), np.concatenate([p.proprio for p in parts]),
                   [s for p in parts for s in p.instructions],
                   np.concatenate([pad(p.candidates, 0.0) for p in parts]),
                   np.concatenate([pad(p.distances, np.inf) for p in parts]),
                   np.concatenate([pad(p.valid, False) for p in parts]),
                   np.concatenate([p.success for p in parts]), [e for p in parts for e in p.episodes])


def preference_pairs(distances: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(N, K, K) bool: [n, i, j] when candidate i is nearer the expert than j at query n (i preferred)."""
    d = np.where(valid, distances, np.inf)
    both = valid[:, :, None] & valid[:, None, :]
    return both & (d[:, :, None] + TIE < d[:, None, :])


def split_by_episode(episodes: list[str], heldout: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, held-out) query indices; whole episodes, at least one of each side."""
    eps = sorted(set(episodes))
    if len(eps) < 2:
        raise ValueError(f"need at least 2 episodes to hold one out, got {len(eps)}")
    n_out = min(len(eps) - 1, max(1, int(round(heldout * len(eps)))))
    order = keyed_generator("rcrm-harness/verifier/split", seed).permutation(len(eps))
    out = {eps[i] for i in order[:n_out]}
    mask = np.array([e in out for e in episodes])
    return np.flatnonzero(~mask), np.flatnonzero(mask)


@contextlib.contextmanager
def deterministic_torch(seed: int) -> Iterator[None]:
    """One thread, deterministic kernels, seeded initialisation; restores torch's settings afterwards."""
    import torch

    threads, strict = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(seed)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(strict)
        torch.set_num_threads(threads)


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    epochs: int = 30
    batch: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    width: int = 64
    heldout: float = 0.25
    value_weight: float = 0.5
    center_weight: float = 1e-3


@dataclass
class Trained:
    net: Any
    spec: InputSpec
    card: dict[str, Any]


def _tensors(q: Queries, vocab: int) -> dict[str, Any]:
    import torch

    words = np.stack([bag_of_words(s, vocab) for s in q.instructions]) if len(q) else np.zeros((0, vocab), np.float32)
    return {"images": torch.from_numpy(np.ascontiguousarray(q.images)),
            "proprio": torch.from_numpy(q.proprio.astype(np.float32)),
            "words": torch.from_numpy(words.astype(np.float32)),
            "candidates": torch.from_numpy(q.candidates.astype(np.float32)),
            "pairs": torch.from_numpy(preference_pairs(q.distances, q.valid)),
            "valid": torch.from_numpy(q.valid),
            "success": torch.from_numpy(q.success.astype(np.float32))}  # NaN: outcome unknown


def _fit_standardisation(net: Any, q: Queries) -> None:
    import torch

    flat = q.candidates.reshape(q.candidates.shape[0], q.candidates.shape[1], -1)[q.valid]
    for name, x in (("proprio", q.proprio.astype(np.float64)), ("chunk", flat.astype(np.float64))):
        mean, std = x.mean(axis=0), x.std(axis=0)
        getattr(net, f"{name}_mean").copy_(torch.from_numpy(mean.astype(np.float32)))
        getattr(net, f"{name}_std").copy_(torch.from_numpy(np.where(std > 1e-6, std, 1.0).astype(np.float32)))


def _loss(net: Any, t: dict[str, Any], idx: Any, cfg: TrainConfig) -> Any:
    import torch
    import torch.nn.functional as F

    h = net.context(t["images"][idx], t["proprio"][idx], t["words"][idx])
    s = net.score(h, t["candidates"][idx])
    valid, pairs = t["valid"][idx], t["pairs"][idx]
    diff = s[:, :, None] - s[:, None, :]
    bt = F.softplus(-diff)[pairs].sum() / pairs.sum().clamp(min=1)
    mean = (s * valid).sum(dim=1) / valid.sum(dim=1).clamp(min=1)
    y = t["success"][idx]
    known = ~torch.isnan(y)
    value = (F.binary_cross_entropy_with_logits(net.value(h)[known], y[known]) if known.any()
             else torch.zeros((), dtype=s.dtype))
    return bt + cfg.center_weight * (mean ** 2).mean() + cfg.value_weight * value


def _scores(net: Any, t: dict[str, Any], n: int) -> tuple[np.ndarray, np.ndarray]:
    """(scores (n, K) with padding at -inf, P(success) (n,)) in batches."""
    import torch

    s_all, p_all = [], []
    with torch.no_grad():
        for lo in range(0, n, 64):
            idx = slice(lo, min(n, lo + 64))
            h = net.context(t["images"][idx], t["proprio"][idx], t["words"][idx])
            s = net.score(h, t["candidates"][idx]).double()
            s_all.append(torch.where(t["valid"][idx], s, torch.tensor(-np.inf, dtype=s.dtype)).numpy())
            p_all.append(torch.sigmoid(net.value(h)).double().numpy())
    if not s_all:
        return np.zeros((0, 0)), np.zeros(0)
    return np.concatenate(s_all), np.concatenate(p_all)


def ranking_metrics(scores: np.ndarray, q: Queries) -> dict[str, Any]:
    """How the scores rank each query's candidates against the expert's distances."""
    pairs = preference_pairs(q.distances, q.valid)
    diff = scores[:, :, None] - scores[:, None, :]
    n_pairs = int(pairs.sum())
    right = float(((diff > 0) & pairs).sum() + 0.5 * ((diff == 0) & pairs).sum())
    d = np.where(q.valid, q.distances, np.inf)
    best = d.min(axis=1)
    pick = d[np.arange(len(q)), np.argmax(scores, axis=1)]
    k = q.valid.sum(axis=1)
    ranked = pairs.any(axis=(1, 2))  # queries where the expert prefers some candidate over another
    return {
        "queries": len(q), "pairs": n_pairs,
        "pairwise_accuracy": right / n_pairs if n_pairs else None,
        "top1_accuracy": float(np.mean(pick[ranked] <= best[ranked] + TIE)) if ranked.any() else None,
        # the share of a query's candidates that are best: 1/K for distances, more where several tie for best
        # (several candidates whose simulations succeed)
        "top1_chance": float(np.mean((d <= best[:, None] + TIE).sum(axis=1)[ranked] / k[ranked]))
        if ranked.any() else None,
        "distance_to_expert": {
            "verifier_pick": float(pick.mean()),
            "first_candidate": float(d[:, 0].mean()),
            "random_candidate": float(np.mean(np.where(q.valid, q.distances, 0.0).sum(axis=1) / k)),
            "nearest_candidate": float(best.mean()),
        },
    }


def value_metrics(p_success: np.ndarray, q: Queries, base_rate: float | None) -> dict[str, Any]:
    """The value head as a failure predictor: AUC, Brier, and the Brier score of the training base rate."""
    known = np.isfinite(q.success)
    eps = {e for e, k in zip(q.episodes, known) if k}
    if not known.any() or base_rate is None:
        return {"queries": 0, "episodes": 0, "failure_rate": None, "auc_failure": None, "brier_failure": None,
                "brier_base_rate": None}
    fail = 1.0 - q.success[known]
    p_fail = 1.0 - p_success[known]
    return {"queries": int(known.sum()), "episodes": len(eps), "failure_rate": float(fail.mean()),
            "auc_failure": auc(p_fail, fail), "brier_failure": brier(p_fail, fail),
            "brier_base_rate": brier(np.full_like(fail, base_rate), fail)}


def train_verifier(data: Queries, spec: InputSpec, cfg: TrainConfig = TrainConfig()) -> Trained:
    """Fit the verifier on the training episodes of `data`; the card measures it on the held-out ones."""
    import torch

    tr_idx, te_idx = split_by_episode(data.episodes, cfg.heldout, cfg.seed)
    train, test = data.subset(tr_idx), data.subset(te_idx)
    if not preference_pairs(train.distances, train.valid).any():
        raise ValueError("no preference pairs in the training episodes (the label ranks every candidate of a query "
                         "equal: equally far from the expert, or the same simulated outcome)")
    start = time.perf_counter()
    with deterministic_torch(cfg.seed):
        net = build_network(spec, cfg.width)
        _fit_standardisation(net, train)
        opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        t_tr = _tensors(train, spec.vocab_size)
        for epoch in range(cfg.epochs):
            net.train()
            order = keyed_generator("rcrm-harness/verifier/batches", cfg.seed, epoch).permutation(len(train))
            for lo in range(0, len(order), cfg.batch):
                idx = torch.from_numpy(order[lo:lo + cfg.batch])
                opt.zero_grad()
                _loss(net, t_tr, idx, cfg).backward()
                opt.step()
        net.eval()
        s_tr, p_tr = _scores(net, t_tr, len(train))
        s_te, p_te = _scores(net, _tensors(test, spec.vocab_size), len(test))
    seconds = time.perf_counter() - start
    known = np.isfinite(train.success)
    base = float(1.0 - train.success[known].mean()) if known.any() else None
    card = {
        "train": {"episodes": len(set(train.episodes)), **ranking_metrics(s_tr, train)},
        "heldout": {"episodes": len(set(test.episodes)), **ranking_metrics(s_te, test),
                    "value": value_metrics(p_te, test, base)},
        "training": {**cfg.__dict__, "seconds": round(seconds, 2), "threads": 1, "torch": torch.__version__},
    }
    return Trained(net, spec, card)
