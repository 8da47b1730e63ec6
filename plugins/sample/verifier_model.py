"""The learned verifier: the reward center's neural channel for sample-and-verify, and its model file.

It reads only what a deployed guard has at a query (both camera images, the proprio, the instruction) and one
candidate chunk, and returns a score; the candidate with the highest score is the one the verifier prefers. A second
head reads the context alone and returns P(episode success): the value channel.

    context  = cnn(camera_1) ++ ... ++ cnn(camera_n) ++ mlp(proprio) ++ linear(bag_of_words(instruction))   -> h
    score(h, chunk) = mlp(h ++ e ++ h * e),   e = mlp(standardised chunk)
    P(success | h)  = sigmoid(mlp(h))

Scores are only compared within one query (the training loss is Bradley-Terry over the query's candidates), so a
score's level carries no meaning across queries: `Verifier.score` returns them centered by the query's mean, the
seed paper's contextual centering with the query as the context.

The model file (`torch.save` of plain tensors and strings, read back with `weights_only=True`) declares what it is:
`role` "verifier", its `inputs` (`InputSpec`: image size, cameras, proprio dimension, chunk shape, vocabulary size),
the sha256 digest of the training dump files, the ReST rounds behind it and the model card. `load_verifier` refuses a
file that is not a verifier, or whose inputs differ from what the caller has, with one line naming the difference.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import UsageError
from harness.infra.frames import resize_frame

ROLE = "verifier"
FORMAT = "rcrm-harness/verifier"
FORMAT_VERSION = 1
ACTION_DIM = 7


@dataclass(frozen=True)
class InputSpec:
    """What the verifier reads; a model is usable only where every field matches what the guard has."""

    image_size: int
    cameras: tuple[str, ...]
    proprio_dim: int
    chunk_len: int
    action_dim: int = ACTION_DIM
    vocab_size: int = 512

    def as_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "cameras": list(self.cameras)}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "InputSpec":
        names = {f.name for f in dataclasses.fields(InputSpec)}
        if set(d) != names:
            raise ValueError(f"input spec fields {sorted(d)}, expected {sorted(names)}")
        return InputSpec(**{**d, "cameras": tuple(d["cameras"])})

    def mismatch(self, **have: Any) -> str | None:
        """The first field whose value differs from `have` (only the fields given are compared), as a phrase."""
        for key, value in have.items():
            mine = getattr(self, key)
            if key == "cameras":
                value = tuple(value)
            if mine != value:
                return f"{key} {value!r} where the model was trained on {mine!r}"
        return None


def bag_of_words(instruction: str, vocab_size: int) -> np.ndarray:
    """A hashed bag of words: each lower-cased word adds 1 at blake2b(word) mod vocab_size; L2-normalised.
    No tokenizer or embedding to download, and stable across processes (Python's `hash` is salted)."""
    v = np.zeros(vocab_size, dtype=np.float32)
    for word in re.findall(r"[a-z0-9]+", instruction.lower()):
        slot = int.from_bytes(hashlib.blake2b(word.encode(), digest_size=8).digest(), "little") % vocab_size
        v[slot] += 1.0
    n = float(np.linalg.norm(v))
    return v / n if n else v


def prepare_images(images: dict[str, np.ndarray], spec: InputSpec) -> np.ndarray:
    """The cameras of `spec`, in its order, resized as the training dump was (`harness.infra.frames.resize_frame`):
    uint8 (n_cameras, size, size, 3). A missing camera is a UsageError: the guard must render it."""
    out = []
    for cam in spec.cameras:
        if cam not in images:
            raise UsageError(f"verifier: the query has no '{cam}' image (has {sorted(images)}); the verifier reads "
                             f"cameras {list(spec.cameras)}")
        img = np.asarray(images[cam])
        if img.shape[0] != spec.image_size:
            img = resize_frame(img, spec.image_size)
        out.append(img)
    return np.stack(out).astype(np.uint8)


def pad_chunks(candidates: np.ndarray, chunk_len: int) -> np.ndarray:
    """K x t x 7 -> K x chunk_len x 7 float32, a shorter chunk held at its last action (as a robot that runs out of
    actions holds still); the training data are padded the same way. A longer chunk is a ValueError."""
    c = np.asarray(candidates, dtype=np.float32)
    if c.ndim != 3 or c.shape[2] != ACTION_DIM or c.shape[1] < 1:
        raise ValueError(f"candidates of shape {c.shape}, expected K x T x {ACTION_DIM}")
    if c.shape[1] > chunk_len:
        raise ValueError(f"chunks of {c.shape[1]} actions, the model reads at most {chunk_len}")
    if c.shape[1] < chunk_len:
        c = np.concatenate([c, np.repeat(c[:, -1:], chunk_len - c.shape[1], axis=1)], axis=1)
    return c


def _torch():
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is in every extra that trains
        raise UsageError("the learned verifier needs torch: pip install 'rcrm-harness[lerobot]'") from None
    return torch


def build_network(spec: InputSpec, width: int = 64):
    """The verifier network for `spec` (a torch.nn.Module with `context`, `score` and `value`)."""
    torch = _torch()
    nn = torch.nn

    class Encoder(nn.Module):
        # Strided convolutions to a 4x4 map that is flattened, not pooled: where a thing is in the frame matters.
        def __init__(self) -> None:
            super().__init__()
            self.conv = nn.Sequential(
                nn.Conv2d(3, 16, 5, stride=2, padding=2), nn.ReLU(),
                nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
                nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
                nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(32 * 16, width), nn.ReLU())

        def forward(self, x):
            return self.conv(x)

    class VerifierNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            chunk_dim = spec.chunk_len * spec.action_dim
            self.encoders = nn.ModuleList([Encoder() for _ in spec.cameras])
            self.proprio = nn.Sequential(nn.Linear(spec.proprio_dim, width), nn.ReLU())
            self.words = nn.Linear(spec.vocab_size, width)
            self.fuse = nn.Sequential(nn.Linear(width * (len(spec.cameras) + 2), 2 * width), nn.ReLU(),
                                      nn.Linear(2 * width, 2 * width))
            self.chunk = nn.Sequential(nn.Linear(chunk_dim, 2 * width), nn.ReLU(), nn.Linear(2 * width, 2 * width))
            self.head = nn.Sequential(nn.Linear(6 * width, 2 * width), nn.ReLU(), nn.Linear(2 * width, 1))
            self.value_head = nn.Sequential(nn.Linear(2 * width, width), nn.ReLU(), nn.Linear(width, 1))
            # input standardisation, fitted on the training data (buffers: saved with the weights)
            self.register_buffer("proprio_mean", torch.zeros(spec.proprio_dim))
            self.register_buffer("proprio_std", torch.ones(spec.proprio_dim))
            self.register_buffer("chunk_mean", torch.zeros(chunk_dim))
            self.register_buffer("chunk_std", torch.ones(chunk_dim))

        def context(self, images, proprio, words):
            """images uint8 (n, cams, H, W, 3); proprio (n, P); words (n, V) -> h (n, 2 width)."""
            x = images.float().div(255.0).permute(0, 1, 4, 2, 3)
            feats = [enc(x[:, i]) for i, enc in enumerate(self.encoders)]
            p = self.proprio((proprio - self.proprio_mean) / self.proprio_std)
            return self.fuse(torch.cat([*feats, p, self.words(words)], dim=1))

        def score(self, h, chunks):
            """h (n, D); chunks (n, K, T, 7) -> scores (n, K)."""
            n, k = chunks.shape[:2]
            e = self.chunk((chunks.reshape(n, k, -1) - self.chunk_mean) / self.chunk_std)
            hk = h[:, None, :].expand(-1, k, -1)
            return self.head(torch.cat([hk, e, hk * e], dim=2))[..., 0]

        def value(self, h):
            """h (n, D) -> logit of P(success) (n,)."""
            return self.value_head(h)[:, 0]

    return VerifierNet()


def weights_digest(state: dict[str, Any]) -> str:
    """sha256 over the state dict's names and bytes, in name order: equal digests, equal weights."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


@dataclass
class Verifier:
    """A loaded verifier: the network in eval mode, what it reads, and what its file declares."""

    spec: InputSpec
    net: Any
    meta: dict[str, Any]

    def score(self, images: dict[str, np.ndarray], proprio: np.ndarray, instruction: str,
              candidates: np.ndarray) -> np.ndarray:
        """Centered scores (K,) of K candidate chunks (K x T x 7) at one query; higher is preferred."""
        torch = _torch()
        try:
            cand = pad_chunks(candidates, self.spec.chunk_len)
        except ValueError as exc:
            raise UsageError(f"verifier: {exc}; retrain it on this backbone's chunks") from None
        p = np.asarray(proprio, dtype=np.float32).reshape(-1)
        if p.shape[0] != self.spec.proprio_dim:
            raise UsageError(f"verifier: proprio of {p.shape[0]} values, the model reads {self.spec.proprio_dim}")
        imgs = prepare_images(images, self.spec)
        with torch.no_grad():
            h = self.net.context(torch.from_numpy(imgs[None]), torch.from_numpy(p[None]),
                                 torch.from_numpy(bag_of_words(instruction, self.spec.vocab_size)[None]))
            s = self.net.score(h, torch.from_numpy(cand[None]))[0].double().numpy()
        return s - s.mean()

    def success_probability(self, images: dict[str, np.ndarray], proprio: np.ndarray, instruction: str) -> float:
        torch = _torch()
        imgs = prepare_images(images, self.spec)
        p = np.asarray(proprio, dtype=np.float32).reshape(1, -1)
        with torch.no_grad():
            h = self.net.context(torch.from_numpy(imgs[None]), torch.from_numpy(p),
                                 torch.from_numpy(bag_of_words(instruction, self.spec.vocab_size)[None]))
            return float(torch.sigmoid(self.net.value(h))[0])


def save_verifier(path: str | Path, net: Any, spec: InputSpec, *, width: int, data_digest: str, rounds: int,
                  card: dict[str, Any]) -> dict[str, Any]:
    """Write the model file; returns its declaration (`meta`), which holds the weights' digest."""
    torch = _torch()
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "role": ROLE, "inputs": spec.as_dict(),
            "width": width, "data_digest": data_digest, "rounds": rounds, "weights_digest": weights_digest(state),
            "card": card}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"meta": json.dumps(meta, sort_keys=True), "state": state}, path)
    return meta


def read_declaration(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(meta, state) of a model file, or a UsageError saying why it is not one. Read with `weights_only=True`: a
    model file is untrusted input and may hold nothing but tensors and strings."""
    torch = _torch()
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"verifier model {path}: no such file (train one with `rcrm-harness verifier train`)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        meta = json.loads(blob["meta"])
        state = blob["state"]
    except Exception as exc:  # any failure to decode is the same answer: this is not a model file
        raise UsageError(f"verifier model {path}: not a model file ({type(exc).__name__}); give the .pt that "
                         f"`rcrm-harness verifier train` wrote") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise UsageError(f"verifier model {path}: not an rcrm-harness model file (format {meta.get('format')!r})")
    return meta, state


def load_verifier(path: str | Path, **expect: Any) -> Verifier:
    """Load a verifier model file. `expect` names input fields the caller has (cameras=..., chunk_len=...,
    proprio_dim=...); a file whose role is not "verifier", or whose inputs differ, is refused with one line."""
    torch = _torch()
    meta, state = read_declaration(path)
    if meta.get("role") != ROLE:
        raise UsageError(f"verifier model {path}: its role is {meta.get('role')!r}, not {ROLE!r}; give a file "
                         f"written by `rcrm-harness verifier train`")
    if meta.get("format_version") != FORMAT_VERSION:
        raise UsageError(f"verifier model {path}: format version {meta.get('format_version')}, this harness reads "
                         f"{FORMAT_VERSION}; retrain it")
    try:
        spec = InputSpec.from_dict(meta["inputs"])
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"verifier model {path}: bad input spec ({exc})") from None
    wrong = spec.mismatch(**expect)
    if wrong:
        raise UsageError(f"verifier model {path}: inputs do not match: {wrong}; retrain it on this setup")
    net = build_network(spec, int(meta.get("width", 64)))
    try:
        net.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise UsageError(f"verifier model {path}: weights do not fit its declared inputs ({first})") from None
    if weights_digest(net.state_dict()) != meta.get("weights_digest"):
        raise UsageError(f"verifier model {path}: weights digest differs from the one it declares (file altered)")
    net.eval()
    return Verifier(spec, net, meta)
