"""Counter-based random streams keyed by what they are for.

Paired arms must see the same stress realisation at every (step, query) they share, even when one arm (the guarded
one) asks the backbone for extra chunks. A shared sequential stream would shift under those extra draws, so every
draw comes from a generator built fresh from its key: (run seed, suite, task, scene, stressor, step, query),
the scene being an official init index or a fresh placement's token (`EpisodeContext.scene`).
Philox is a counter-based bit generator; the key goes through `SeedSequence`, so nearby keys give unrelated streams.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

import numpy as np

KeyPart = int | str


def _words(part: KeyPart) -> list[int]:
    if isinstance(part, bool) or not isinstance(part, (int, str)):
        raise TypeError(f"key parts are ints or strings, got {part!r}")
    if isinstance(part, int):
        # Negative and large ints map injectively onto 32-bit words (sign word first).
        sign = 1 if part < 0 else 0
        magnitude = abs(part)
        words = [sign]
        while True:
            words.append(magnitude & 0xFFFFFFFF)
            magnitude >>= 32
            if not magnitude:
                break
        return [len(words)] + words
    digest = hashlib.blake2b(part.encode("utf-8"), digest_size=16).digest()
    return [0xFFFFFFFF] + [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]


def key_words(key: Iterable[KeyPart]) -> list[int]:
    """The entropy words of a key; distinct keys give distinct word lists."""
    out: list[int] = []
    for part in key:
        out.extend(_words(part))
    return out


def keyed_generator(*key: KeyPart) -> np.random.Generator:
    """A fresh generator determined only by `key`: the same key always gives the same draws."""
    seq = np.random.SeedSequence(key_words(key))
    return np.random.Generator(np.random.Philox(seq))


def stable_hash(*key: KeyPart, digits: int = 12) -> str:
    """A short hex digest of a key, stable across processes and Python versions."""
    h = hashlib.blake2b(digest_size=16)
    for word in key_words(key):
        h.update(word.to_bytes(4, "little"))
    return h.hexdigest()[:digits]
