"""How RCRM-Guard explains itself: a candidate chunk as the reward center scored it, and the JSON-safe pieces of the
decision records (rounded numbers, no NaN, no "-0.0")."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.plugins.rcrm.features import RULES, ChunkFeatures


def num(x: float, nd: int = 5) -> float | None:
    x = float(x)
    return round(x, nd) + 0.0 if np.isfinite(x) else None  # + 0.0: no "-0.0" in the records


def vec(a: np.ndarray, nd: int = 4) -> list[float | None]:
    return [num(v, nd) for v in np.asarray(a, dtype=np.float64).reshape(-1)]


@dataclass
class Eval:
    """One candidate chunk as the reward center sees it."""

    chunk: np.ndarray
    feats: ChunkFeatures
    raw: np.ndarray
    channels: dict[str, np.ndarray]
    key: str
    mean_before: float
    count: int
    centered: np.ndarray
    p: float
    risk: float
    rule_hits: np.ndarray  # (k, len(RULES)) bool
    suspicious: np.ndarray  # (k,) bool
    flagged: bool

    @property
    def worst(self) -> int:
        return int(np.argmin(self.centered))

    def summary(self) -> dict[str, Any]:
        i = self.worst
        rules = {name: np.flatnonzero(self.rule_hits[:, j]).tolist() for j, name in enumerate(RULES)
                 if self.rule_hits[:, j].any()}
        return {
            "p": num(self.p, 6),
            "risk": num(self.risk, 4),
            "flagged": bool(self.flagged),
            "rules": rules,
            "suspicious": np.flatnonzero(self.suspicious).tolist(),
            "worst": {
                "i": i,
                "key": self.key,
                "raw": num(self.raw[i]),
                "channels": {k: num(v[i]) for k, v in self.channels.items()},
                "mean_before": num(self.mean_before),
                "count": self.count,
                "centered": num(self.centered[i]),
            },
        }


@dataclass
class Candidate:
    name: str
    ev: Eval
    queries: int

    def order(self) -> tuple[float, int, float]:
        return (round(self.ev.risk, 9), self.queries, 0.0)


def vec_rows(chunk: np.ndarray) -> list[list[float | None]]:
    return [vec(row, 6) for row in np.asarray(chunk, dtype=np.float64)]


def changed_rows(before: np.ndarray, after: np.ndarray) -> list[int]:
    b = np.asarray(before, dtype=np.float64)
    a = np.asarray(after, dtype=np.float64)
    if a.shape != b.shape:
        return list(range(len(a)))
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    return np.flatnonzero(~same.all(axis=1)).tolist()


def change_log(before: np.ndarray, after: np.ndarray, rows: list[int]) -> list[dict[str, Any]]:
    """Decision-record entries of the changed rows; a repair may return a chunk of another length than it got (a
    vote over re-queries of a channel that drops actions), so a row may exist on one side only (None)."""
    return [{"i": i, "before": vec(before[i]) if i < len(before) else None,
             "after": vec(after[i]) if i < len(after) else None} for i in rows]


def brief(ev: Eval) -> dict[str, Any]:
    s = ev.summary()
    return {"p": s["p"], "risk": s["risk"], "flagged": s["flagged"], "rules": s["rules"],
            "centered": s["worst"]["centered"], "channels": s["worst"]["channels"]}
