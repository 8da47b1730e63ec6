"""`rcrm-harness audit` for RCRM-Guard: every repair's risk recomputed from what the record holds, not re-read from
the guard's log.

For each guarded record, from its `evidence` (`audit.Evidence`: every query's step, proprio and received chunk, the
returned chunk of every repair, the executed actions that differ from a returned row) and the run's calibration and
models, each checked against the digest the record names:

1. the trajectory the evidence implies is the one the episode loop ran: its `actions_digest`, `steps` and
   `policy_queries`, which the loop writes, not the guard;
2. the guard's state is rebuilt query by query with the guard's own code (history from the executed actions,
   context center from the received chunks' scores), every received chunk is scored again, and each repair's risk
   before (the received chunk) and after (the returned one) is recomputed and compared with the `repairs` log and
   the decision records; a returned chunk that differs from the received one with no repair logged, or a logged
   repair whose executed chunk is the received one, is a problem;
3. the counts agree: reviewed and flagged chunks, interventions, extra queries (against the loop's backbone calls);
4. the log is held against the rule (`RcrmGuard.audit`: the threshold and C_max).

What this cannot prove is in docs/guard.md ("The audit: what it can and cannot prove").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext
from harness.pipeline.episode import actions_digest
from harness.plugins.rcrm.audit import Query, executed_actions, num, ran_digest, read_evidence
from harness.plugins.rcrm.calibration import read
from harness.plugins.rcrm.centering import context_key
from harness.plugins.rcrm.channels import load_channel_model
from harness.plugins.rcrm.features import Workspace, phase_of
from harness.plugins.rcrm.mlp import file_sha256
from harness.plugins.rcrm.params import RcrmParams, switches

# Logged risks are rounded to 6 digits (`audit.num`); the recomputation runs the same code on the same numbers.
TOL = 2e-6


def input_files(params: RcrmParams, calibration: str | None) -> dict[str, dict[str, Any]]:
    """The models and calibration a run reads, with their sha256 (for the manifest)."""
    out: dict[str, dict[str, Any]] = {}
    for slot in ("neural", "value"):
        spec = getattr(params, slot)
        if not spec:
            continue
        model = load_channel_model(spec, slot)
        names = getattr(model, "input_names", None)
        out[slot] = {"spec": spec, "sha256": file_sha256(spec) if spec.endswith(".npz") else None,
                     "role": getattr(model, "role", None), "inputs": getattr(model, "inputs", None),
                     "input_dim": len(names) if names is not None else None}
    if calibration:
        out["calibration"] = {"path": calibration, "sha256": file_sha256(calibration),
                              "digest": read(calibration)["digest"]}
    return out


def _differs(logged: Any, recomputed: float) -> bool:
    return not isinstance(logged, (int, float)) or isinstance(logged, bool) or abs(logged - num(recomputed, 6)) > TOL


def _first_difference(a: Any, b: Any, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                return _first_difference(a.get(key), b.get(key), f"{where}.{key}" if where else key)
    return f"{where}: {a!r} logged, {b!r} recomputed"


def by_step(problems: list[str]) -> list[str]:
    """One line per step: what the rule and the recomputation each found wrong with one repair, together."""
    out: list[str] = []
    where: dict[str, int] = {}
    for line in problems:
        head, sep, rest = line.partition(": ")
        if not (sep and head.startswith("step ")):
            out.append(line)
        elif head in where:
            out[where[head]] += f"; {rest}"
        else:
            where[head] = len(out)
            out.append(line)
    return out


class Auditor:
    """Loads the run's calibration and models once (as a worker does), then audits one record per call."""

    def __init__(self, guard_cls: Any, params: RcrmParams, calibration: str | None) -> None:
        self.cls = guard_cls
        self.params = params
        self.replays = switches(params).score and switches(params).repair
        self.guard = guard_cls(params)
        self.guard.load(calibration)
        self.rederived = 0
        self.skipped = 0

    def summary(self) -> str:
        line = f"risks recomputed from the evidence of {self.rederived} episodes"
        return line + (f" ({self.skipped} ended in an error: their log checked against the rule only)"
                       if self.skipped else "")

    def __call__(self, record: Any) -> list[str] | None:
        report = record.guard_report or {}
        try:
            problems = self.cls.audit(report, self.params)
        except (TypeError, ValueError) as exc:
            return [f"repairs: the log is malformed ({exc})"]
        if problems is None or not self.replays:
            return problems
        if record.error is not None:
            self.skipped += 1
            return problems
        problems = list(problems) + self._digests(report)
        if "evidence" not in report:
            return problems + ["evidence: the record holds none (written before the audit recomputed risks); rerun "
                               "the episode to audit it"]
        try:
            queries, overrides = read_evidence(report["evidence"])
            executed = executed_actions(queries, overrides)
        except ValueError as exc:
            return problems + [f"evidence: {exc}"]
        self.rederived += 1
        problems += self._trajectory(record, queries, executed)
        try:
            problems += self._replay(record, report, queries, executed, overrides)
        except (TypeError, ValueError, KeyError, IndexError) as exc:  # a record is untrusted: a bad one is a line
            problems.append(f"the guard report is malformed ({type(exc).__name__}: {exc})")
        return by_step(problems)

    def _digests(self, report: dict[str, Any]) -> list[str]:
        out = []
        expected = self.guard.fitted.meta.get("digest")
        if report.get("calibration") != expected:
            out.append(f"calibration: digest {report.get('calibration')!r} in the record, the run's calibration "
                       f"file has {expected!r}")
        models = report.get("models") or {}
        loaded = self.guard.model_digests
        for slot in sorted(set(models) | set(loaded)):
            if models.get(slot) != loaded.get(slot):
                now = (f"the run's {slot} model file has {loaded[slot]!r}" if loaded.get(slot)
                       else f"the run loads no {slot} model file")
                out.append(f"models.{slot}: sha256 {models.get(slot)!r} in the record, {now}")
        return out

    def _trajectory(self, record: Any, queries: list[Query], executed: np.ndarray) -> list[str]:
        out = []
        digest = actions_digest(executed)
        if digest != record.actions_digest:
            out.append(f"evidence: its {len(executed)} executed actions have digest {digest}, the episode loop "
                       f"recorded {record.actions_digest} for {record.steps} steps (an action of a chunk, a "
                       f"returned chunk or an override differs from what ran)")
        if len(queries) != record.policy_queries:
            out.append(f"evidence: {len(queries)} queries, the episode loop counted {record.policy_queries}")
        done = 0
        for q in queries:
            rows = executed[done:done + q.executed]
            done += q.executed
            if ran_digest(rows) != q.ran:
                what = "the returned chunk" if q.repaired else "the received chunk"
                out.append(f"step {q.step}: evidence: the {q.executed} executed actions that {what} implies are not "
                           f"the ones that ran after this query (digest {ran_digest(rows)}, {q.ran} as they ran)")
        return out

    def _replay(self, record: Any, report: dict[str, Any], queries: list[Query], executed: np.ndarray,
                overrides: dict[int, np.ndarray]) -> list[str]:
        """The guard's own scoring, state rebuilt from the evidence, against every logged risk and count."""
        p, g = self.params, self.guard
        g.reset(record.instruction, EpisodeContext(record.suite, record.task_id, record.task_name,
                                                   record.init_index, record.seed, record.arm, record.max_steps))
        g.evidence = None  # the replay records nothing
        out: list[str] = []
        repairs: dict[int, list[Any]] = {}
        for entry in report.get("repairs") or []:
            if int(entry[0]) in repairs:
                out.append(f"step {entry[0]}: repairs: logged twice")
            repairs[int(entry[0])] = entry
        decisions = {d.get("step"): d for d in report.get("decisions") or []
                     if isinstance(d, dict) and d.get("kind") == "chunk" and "received" in d}
        flagged = 0
        done = 0
        for q in queries:
            if g.workspace is None:
                g.workspace = Workspace.around(q.proprio[:3])
            key = context_key(p.context, g.task_id, phase_of(q.proprio), q.step, p.bucket)
            ev = g._evaluate(q.received, q.proprio, key)
            flagged += int(ev.flagged)
            logged = repairs.get(q.step)
            after = g._evaluate(q.returned, q.proprio, key).risk if q.repaired else None
            if q.repaired and logged is None:
                out.append(f"step {q.step}: the executed chunk differs from the received one, and no repair is logged")
            elif logged is not None and after is None:
                out.append(f"step {q.step}: a repair is logged (rho {logged[1]} -> {logged[2]}), but the chunk that "
                           f"ran is the one received")
            elif logged is not None and after is not None:
                for name, value, recomputed in (("rho before", logged[1], ev.risk), ("rho after", logged[2], after)):
                    if _differs(value, recomputed):
                        out.append(f"step {q.step}: repairs: {name} {value} logged, {num(recomputed, 6)} recomputed "
                                   f"from the evidence")
            d = decisions.get(q.step)
            if d is not None:
                summary = ev.summary()
                if d["received"] != summary:
                    out.append(f"step {q.step}: decision received.{_first_difference(d['received'], summary)}")
                if d.get("accepted") and after is not None:
                    for name, recomputed in (("rho_before", ev.risk), ("rho_after", after)):
                        if _differs(d.get(name), recomputed):
                            out.append(f"step {q.step}: decision {name} {d.get(name)} logged, "
                                       f"{num(recomputed, 6)} recomputed from the evidence")
            # what observe() did after this query: the context center takes the received chunk's scores, the
            # history the executed actions
            g._raw, g._key, g._pos = ev.raw, key, 0
            for a in executed[done:done + q.executed]:
                g.observe(a, None)  # type: ignore[arg-type]  # observe reads only the action
            done += q.executed
        return out + self._counts(record, report, queries, flagged, overrides)

    def _counts(self, record: Any, report: dict[str, Any], queries: list[Query], flagged: int,
                overrides: dict[int, np.ndarray]) -> list[str]:
        out = []
        repaired = sum(q.repaired for q in queries)
        by = report.get("interventions_by") or {}
        extra = record.backbone_queries + record.channel_redraws - record.policy_queries
        checks = (
            ("reviewed", report.get("reviewed"), len(queries), "queries in the evidence"),
            ("flagged", report.get("flagged"), flagged, "received chunks the recomputation flags"),
            ("repairs", len(report.get("repairs") or []), repaired, "returned chunks that differ from the received"),
            ("interventions", report.get("interventions"), sum(by.values()), "the sum of interventions_by"),
            ("interventions_by (chunk repairs)", sum(v for k, v in by.items() if k != "action"), repaired,
             "returned chunks that differ from the received"),
            ("extra_queries", report.get("extra_queries"), extra,
             "the loop's backbone calls and channel re-draws beyond its own queries"),
        )
        for name, logged, recomputed, what in checks:
            if logged != recomputed:
                out.append(f"{name}: {logged} logged, {recomputed} {what}")
        if by.get("action", 0) > len(overrides):
            out.append(f"interventions_by.action: {by.get('action')} logged, only {len(overrides)} executed actions "
                       f"differ from the chunk returned")
        return out
