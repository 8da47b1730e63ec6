"""How RCRM-Guard explains itself: a candidate chunk as the reward center scored it, the JSON-safe pieces of the
decision records (rounded numbers, no NaN, no "-0.0"), and the evidence `rcrm-harness audit` re-derives every
repair from (`Evidence`, exact numbers)."""

from __future__ import annotations

import base64
import binascii
import hashlib
from dataclasses import dataclass, field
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
    """A proposed repair: its kind (`project`, `sample`, `vote`, `plan`, or the search strategy that found it: what
    the guard's report counts interventions by), its name in the decision record (`vote4+project`), its score."""

    kind: str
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


# -- the audit's evidence ------------------------------------------------------------------------------------------

ENCODING = "base64 of little-endian float64, row-major"
ACTION_DIM = 7
PROPRIO_DIM = 8


def pack(rows: np.ndarray) -> str:
    """Exact numbers (NaN and infinities included, which a rounded JSON list cannot hold) as one short string."""
    return base64.b64encode(np.ascontiguousarray(rows, dtype="<f8").tobytes()).decode("ascii")


def unpack(text: Any, cols: int) -> np.ndarray:
    """The rows `pack` wrote; ValueError for anything else (a record is untrusted input)."""
    if not isinstance(text, str):
        raise ValueError(f"expected a packed string, got {type(text).__name__}")
    try:
        raw = base64.b64decode(text.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError) as exc:
        raise ValueError(f"not base64 ({exc})") from None
    if len(raw) % (8 * cols):
        raise ValueError(f"{len(raw)} bytes is not a whole number of {cols}-column float64 rows")
    return np.frombuffer(raw, dtype="<f8").astype(np.float64).reshape(-1, cols)


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


@dataclass
class Evidence:
    """What the audit needs to recompute every risk the guard logged, exactly: for each backbone query its step,
    the proprio the guard read, the chunk as received and how many of the executed actions followed it; the chunk
    the guard returned where it differs from the received one (a repair); and every executed action that differs
    from the returned chunk's row (the guard's per-action check, or a layer below it). From these the audit
    rebuilds the executed trajectory (checked against the episode loop's own `actions_digest`), the guard's
    history and context center at every query, and each repair's risk before and after. Only the queries' inputs
    are kept: the executed actions are the returned rows, so a record grows by about one chunk per query (~100
    bytes a step). Each query also keeps a short digest of the actions that ran after it, taken as they ran: the
    loop's digest proves the trajectory, this one says at which query an edit lies."""

    queries: list[list[int]] = field(default_factory=list)  # [step, received rows, returned rows, executed]
    proprio: list[np.ndarray] = field(default_factory=list)
    received: list[np.ndarray] = field(default_factory=list)
    returned: list[tuple[int, np.ndarray]] = field(default_factory=list)
    overrides: list[tuple[int, np.ndarray]] = field(default_factory=list)
    ran: list[Any] = field(default_factory=list)  # per query: a digest of the executed actions, fed as they run
    _current: np.ndarray | None = None

    def query(self, step: int, proprio: np.ndarray, received: np.ndarray, returned: np.ndarray) -> None:
        rec = np.asarray(received, dtype=np.float64).reshape(-1, ACTION_DIM)
        out = np.asarray(returned, dtype=np.float64).reshape(-1, ACTION_DIM)
        self.queries.append([int(step), len(rec), len(out), 0])
        self.proprio.append(np.asarray(proprio, dtype=np.float64).reshape(PROPRIO_DIM))
        self.received.append(rec.copy())
        if not same(rec, out):
            self.returned.append((int(step), out.copy()))
        self.ran.append(hashlib.blake2b(digest_size=8))
        self._current = out

    def executed(self, action: np.ndarray) -> None:
        if not self.queries or self._current is None:
            return
        q = self.queries[-1]
        a = np.asarray(action, dtype=np.float64).reshape(ACTION_DIM)
        pos = q[3]
        if pos >= len(self._current) or not same(a, self._current[pos]):
            self.overrides.append((q[0] + pos, a.copy()))
        self.ran[-1].update(a.astype("<f8").tobytes())
        q[3] += 1

    def as_dict(self) -> dict[str, Any]:
        rows = np.vstack(self.received) if self.received else np.zeros((0, ACTION_DIM))
        props = np.vstack(self.proprio) if self.proprio else np.zeros((0, PROPRIO_DIM))
        return {"encoding": ENCODING, "queries": [list(q) for q in self.queries], "proprio": pack(props),
                "received": pack(rows), "returned": [[s, pack(a)] for s, a in self.returned],
                "overrides": [[s, pack(a[None, :])] for s, a in self.overrides],
                "ran": [h.hexdigest() for h in self.ran]}


def ran_digest(actions: np.ndarray) -> str:
    """`Evidence.ran`'s digest of a query's executed actions."""
    h = hashlib.blake2b(digest_size=8)
    for a in np.asarray(actions, dtype=np.float64).reshape(-1, ACTION_DIM):
        h.update(a.astype("<f8").tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class Query:
    """One backbone query as the evidence holds it."""

    step: int
    proprio: np.ndarray
    received: np.ndarray
    returned: np.ndarray
    repaired: bool
    executed: int
    ran: str  # the digest of its executed actions, as they ran


def read_evidence(doc: Any) -> tuple[list[Query], dict[int, np.ndarray]]:
    """(queries, overrides by step) from a record's `evidence`; ValueError naming what is malformed."""
    if not isinstance(doc, dict) or doc.get("encoding") != ENCODING:
        raise ValueError(f"evidence is not a dict with encoding {ENCODING!r}")
    queries = doc.get("queries")
    if not isinstance(queries, list) or not all(isinstance(q, list) and len(q) == 4 and
                                                all(isinstance(x, int) and x >= 0 for x in q) for q in queries):
        raise ValueError("evidence.queries must be a list of [step, received rows, returned rows, executed]")
    props = unpack(doc.get("proprio"), PROPRIO_DIM)
    rows = unpack(doc.get("received"), ACTION_DIM)
    if len(props) != len(queries) or len(rows) != sum(q[1] for q in queries):
        raise ValueError(f"evidence holds {len(props)} proprio rows and {len(rows)} received actions for "
                         f"{len(queries)} queries of {sum(q[1] for q in queries)} actions")

    def by_step(name: str) -> dict[int, np.ndarray]:
        entries = doc.get(name)
        if not isinstance(entries, list) or not all(isinstance(e, list) and len(e) == 2 and isinstance(e[0], int)
                                                    for e in entries):
            raise ValueError(f"evidence.{name} must be a list of [step, packed rows]")
        return {e[0]: unpack(e[1], ACTION_DIM) for e in entries}

    returned, overrides = by_step("returned"), by_step("overrides")
    ran = doc.get("ran")
    if not isinstance(ran, list) or len(ran) != len(queries) or not all(isinstance(x, str) for x in ran):
        raise ValueError("evidence.ran must hold one digest string per query")
    out: list[Query] = []
    start = 0
    for (step, n_received, n_returned, n_executed), proprio, digest in zip(queries, props, ran):
        received = rows[start:start + n_received]
        start += n_received
        chunk = returned.get(step, received)
        if len(chunk) != n_returned:
            raise ValueError(f"evidence at step {step}: the returned chunk has {len(chunk)} rows, the query says "
                             f"{n_returned}")
        out.append(Query(step, proprio, received, chunk, step in returned, n_executed, digest))
    unknown = sorted(set(returned) - {q.step for q in out})
    if unknown:
        raise ValueError(f"evidence.returned names step {unknown[0]}, which is no query's step")
    return out, {s: a[0] for s, a in overrides.items() if len(a) == 1}


def executed_actions(queries: list[Query], overrides: dict[int, np.ndarray]) -> np.ndarray:
    """The trajectory the evidence implies: each query's returned rows as far as they ran, overrides applied."""
    out = []
    for q in queries:
        for i in range(q.executed):
            step = q.step + i
            if step in overrides:
                out.append(overrides[step])
            elif i < len(q.returned):
                out.append(q.returned[i])
            else:
                raise ValueError(f"evidence at step {step}: an executed action beyond the returned chunk has no "
                                 f"override")
    return np.array(out, dtype=np.float64).reshape(-1, ACTION_DIM)
