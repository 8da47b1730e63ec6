"""RCRM-Guard: the seed paper's reward-centered, risk-calibrated test-time verifier as a guard plugin.

At each backbone query the guard scores the chunk as the action channel delivered it with the reward center
(`channels.py`), centers the score by context (`centering.py`), reads its risk off the clean calibration
(`calibration.py`), and only when the chunk is flagged looks for a repair (`repair.py`): the cheap ones first
(project onto the rules, fall back to the consistent part of the plan), then re-queries with a vote, within the
cost budget. A repair is applied only when it lowers the estimated risk by at least `risk_threshold`. Just before
each action is executed the rules are checked once more against the actual state (the end effector has moved since
the query). Every intervention, and every flagged chunk left alone, is a decision record in the episode's report.

The guard reads only what any guard gets: the chunk, the observation (never `obs.privileged`), the episode's
executed actions, the task id of the episode context, and its calibration file. It never learns which stressor
runs.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext, Observation
from harness.interfaces.guard import Guard, Requery
from harness.plugins.rcrm.calibration import Fitted, collect, episodes_of, fit, read, risk_of_p
from harness.plugins.rcrm.centering import ContextCenter, context_key
from harness.plugins.rcrm.channels import RewardCenter, load_channel_model
from harness.plugins.rcrm.audit import Candidate, Eval, Evidence, brief, change_log, changed_rows, num, vec, vec_rows
from harness.plugins.rcrm.features import RULES, History, Workspace, compute, phase_of, same_gripper, switch_to
from harness.plugins.rcrm.mlp import model_digests
from harness.plugins.rcrm.params import RcrmParams, switches
from harness.plugins.rcrm.repair import Budget, admissible, plan_fallback, project, vote
from harness.plugins.rcrm.search import Search, SearchBudget, run_search
from harness.plugins.rcrm.shipped import SHIPPED_DIR, shipped_calibration
from harness.infra.rng import keyed_generator

TRACE_LIMIT = 64
STEP_LIMIT = 400
EPS = 1e-12
REVERSAL = RULES.index("reversal")


class RcrmGuard(Guard):
    name = "rcrm"
    version = "1.0"
    summary = ("RCRM-Guard: reward center (rule/heuristic/neural/value), contextual centering, clean-calibrated "
               "risk, budgeted repair (project, plan, re-query vote)")
    Params = RcrmParams
    uses_calibration = True
    default = True  # `--guard on`
    recording_opts = (("variant", "record"),)

    @classmethod
    def check_params(cls, params: RcrmParams, calibration: str | None) -> None:
        """Checked in the parent before anything is written: models load (with the role and inputs their slot
        expects) and the calibration file is valid."""
        load_channel_model(params.neural, "neural")
        load_channel_model(params.value, "value")
        if calibration:
            read(calibration)

    @classmethod
    def calibration_episodes(cls, calibration_path: str) -> set[str]:
        return episodes_of(read(calibration_path))

    @classmethod
    def record_label(cls, params: RcrmParams) -> str:
        return f"{cls.name}:{params.variant}" if params.variant else cls.name

    @classmethod
    def default_calibration(cls, guard_opts: dict[str, str], backbone: str, backbone_opts: tuple,
                            suite: str) -> str | None:
        if guard_opts.get("variant") == "record":
            return None  # the recording variant reads no calibration: it is what makes one
        path = shipped_calibration(backbone, suite, backbone_opts)
        return str(path) if path is not None else None

    @classmethod
    def calibration_note(cls, calibration: str | None) -> str:
        if calibration is None:
            label = "none (rule channel only; `rcrm-harness calibrate` writes one)"
        elif Path(calibration).parent == SHIPPED_DIR:
            label = (f"shipped with rcrm-harness ({Path(calibration).name}: clean fresh placements, none of the "
                     f"official init states; --calibration none to drop it)")
        else:
            label = calibration
        return f"RCRM-Guard calibration: {label}"

    @classmethod
    def calibration_document(cls, guarded: list[Any], meta: dict[str, Any]) -> dict[str, Any]:
        return collect(guarded, meta)

    def __init__(self, params: RcrmParams) -> None:
        super().__init__(params)
        self.sw = switches(params)
        self.center = RewardCenter(
            weights={"rule": params.alpha, "heuristic": params.beta, "neural": params.gamma, "value": params.delta},
            enabled={"rule": self.sw.rule, "heuristic": self.sw.heuristic, "neural": self.sw.score,
                     "value": self.sw.score},
        )
        self.fitted = Fitted(dwell=params.gripper_dwell)
        self.model_digests: dict[str, str | None] = {}
        self._reset_episode(None)

    # -- lifecycle -------------------------------------------------------------------------------------------------
    @classmethod
    def audit(cls, report: dict[str, Any], params: RcrmParams) -> list[str]:
        """Every accepted chunk repair lowered rho by at least `risk_threshold` within C_max (per step and episode).

        Read from the report's `repairs` log ([step, rho before, rho after, extra queries] of every accepted chunk
        repair, kept whatever `log_limit` drops of the full decision records)."""
        problems = []
        repairs = report.get("repairs")
        if repairs is None:
            return ["the report has no repair log (a guard older than the audit): rerun to audit"]
        for step, before, after, queries in repairs:
            if after is None or before is None or before - after < params.risk_threshold - 1e-6:
                problems.append(f"step {step}: rho {before} -> {after} lowers the risk by less than "
                                f"risk_threshold {params.risk_threshold}")
            if queries > params.max_queries_step:
                problems.append(f"step {step}: {queries} extra queries > max_queries_step {params.max_queries_step}")
        if int(report.get("extra_queries") or 0) > params.max_queries_episode:
            problems.append(f"{report['extra_queries']} extra queries in the episode > max_queries_episode "
                            f"{params.max_queries_episode}")
        return problems

    @classmethod
    def auditor(cls, params: RcrmParams, calibration: str | None) -> Any:
        """`audit` on the log, and every repair's risk recomputed from the record's evidence
        (`harness.plugins.rcrm.rederive`)."""
        from harness.plugins.rcrm.rederive import Auditor

        return Auditor(cls, params, calibration)

    @classmethod
    def input_files(cls, params: RcrmParams, calibration: str | None) -> dict[str, dict[str, Any]]:
        from harness.plugins.rcrm.rederive import input_files

        return input_files(params, calibration)

    @property
    def risk_source(self) -> str:
        if self.center.neural is not None and self.sw.score:
            return "failure predictor"
        return "clean p-value" if self.fitted.calibrated else "rules"

    @property
    def gripper_min(self) -> float:
        """The weakest valid gripper command: the parameter, or the calibration's weaker clean one."""
        g = self.fitted.gripper_min
        return self.params.gripper_min if g is None else g

    def load(self, calibration_path: str | None) -> None:
        self.center.neural = load_channel_model(self.params.neural, "neural")
        self.center.value = load_channel_model(self.params.value, "value")
        self.model_digests = model_digests({"neural": self.params.neural, "value": self.params.value})
        if calibration_path and self.sw.score and self.sw.repair:
            self.fitted = fit(read(calibration_path), self.params, self.center)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self._reset_episode(context)

    def _reset_episode(self, context: EpisodeContext | None) -> None:
        p = self.params
        self.task_id = context.task_id if context is not None else 0
        self.episode_key = (context.suite, context.task_id, context.scene, context.seed) if context else ()
        self.evaluations = 0
        self.hist = History()
        self.cc = ContextCenter(self.fitted.priors, p.prior_count, enabled=self.sw.center)
        self.budget = Budget(p.max_queries_step, p.max_queries_episode, p.max_latency_s)
        self.workspace: Workspace | None = self.fitted.workspace
        self.latency = 0.0
        self.reviewed = 0
        self.flagged = 0
        self.interventions = 0
        self.changed_actions = 0
        self.kept_flagged = 0
        self.by: dict[str, int] = {}
        self.steps: list[int] = []
        self.decisions: list[dict[str, Any]] = []
        self.repairs: list[list[Any]] = []
        self.dropped = 0
        self.trace: list[dict[str, Any]] = []
        self.trace_dropped = 0
        self.rec_chunks: list[dict[str, Any]] = []
        # what `rcrm-harness audit` recomputes every repair's risk from (the variants that repair by risk)
        self.evidence = Evidence() if self.sw.score and self.sw.repair else None
        self._raw: np.ndarray | None = None
        self._key: str | None = None
        self._pos = 0

    # -- the guard interface ---------------------------------------------------------------------------------------
    def review(self, chunk: np.ndarray, obs: Observation, requery: Requery) -> np.ndarray:
        started = time.perf_counter()
        try:
            out = self._review(np.asarray(chunk), obs, requery)
        finally:
            self._spent(started)
        self._pos = 0
        if self.evidence is not None:
            self.evidence.query(int(obs.step), obs.proprio, chunk, out)
        return out

    def before_execute(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        if not (self.sw.rule and self.sw.repair and self.sw.score):
            return action
        started = time.perf_counter()
        try:
            return self._check_action(np.asarray(action, dtype=np.float64), obs)
        finally:
            self._spent(started)

    def observe(self, action: np.ndarray, obs: Observation) -> None:
        started = time.perf_counter()
        if self._raw is not None and self._key is not None and self._pos < len(self._raw):
            self.cc.update(self._key, float(self._raw[self._pos]))
        if self.rec_chunks:
            self.rec_chunks[-1]["executed"] += 1
        self.hist.push(action)
        self._pos += 1
        if self.evidence is not None:
            self.evidence.executed(action)
        self._spent(started)

    def report(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "variant": self.params.variant,
            "calibrated": self.fitted.calibrated,
            "calibration": self.fitted.meta.get("digest"),
            "channels": self.center.active() if self.sw.score else [],
            "reviewed": self.reviewed,
            "flagged": self.flagged,
            "interventions": self.interventions,
            "changed_actions": self.changed_actions,
            "interventions_by": dict(sorted(self.by.items())),
            "kept_flagged": self.kept_flagged,
            "extra_queries": self.budget.used,
            "reward_center_evaluations": self.evaluations,
            "budget_refused": self.budget.refused,
            "added_latency_s": round(self.latency, 4),
            "intervention_steps": self.steps[:STEP_LIMIT],
            "decisions": self.decisions,
            "repairs": self.repairs,
            "decisions_dropped": self.dropped,
            "trace": self.trace,
            "trace_dropped": self.trace_dropped,
        }
        if self.params.variant == "record":
            out["calibration"] = {"chunks": self.rec_chunks}
        if self.model_digests:
            out["models"] = self.model_digests
        if self.evidence is not None:
            out["evidence"] = self.evidence.as_dict()
        return out

    def describe(self) -> dict[str, Any]:
        return {"variant": self.params.variant, **self.fitted.describe()}

    # -- internals -------------------------------------------------------------------------------------------------
    def _spent(self, started: float) -> None:
        self.latency += time.perf_counter() - started
        self.budget.latency = self.latency

    def _log(self, decision: dict[str, Any]) -> None:
        if len(self.decisions) < self.params.log_limit:
            self.decisions.append(decision)
        else:
            self.dropped += 1

    def _intervened(self, step: int, kind: str, n_changed: int) -> None:
        self.interventions += 1
        self.changed_actions += n_changed
        self.by[kind] = self.by.get(kind, 0) + 1
        self.steps.append(step)

    def _evaluate(self, chunk: np.ndarray, proprio: np.ndarray, key: str) -> Eval:
        p = self.params
        self.evaluations += 1
        f = compute(chunk, self.hist, proprio, self.workspace, self.gripper_min, self.fitted.dwell,
                    self.fitted.strict_switch, self.fitted.bounds_tol)
        raw, channels = self.center.raw(f)
        mean, count = self.cc.before(key)
        mu = mean if self.sw.center else 0.0
        centered = raw - mu
        hits = (f.rule > EPS) if self.sw.rule else np.zeros_like(f.rule, dtype=bool)
        hit_any = hits.any(axis=1)
        # rho, the paper's risk: the failure predictor's calibrated probability when one is loaded (the chunk's
        # worst action); without one, the clean calibration's p-value turned into a risk.
        fp = self.center.failure_probability(f)
        if self.fitted.calibrated:
            assert self.fitted.chunk_ref is not None and self.fitted.action_ref is not None
            pv = self.fitted.chunk_ref.p_value(float(centered.min()))
            risk = float(fp.max()) if fp is not None else risk_of_p(pv, p.risk_decades)
            action_p = np.array([self.fitted.action_ref.p_value(float(c)) for c in centered])
            flagged = pv <= p.false_alarm
        else:
            # Out of the box: no clean reference, so only hard rules (and a learned failure predictor) count.
            risk = float(fp.max()) if fp is not None else 0.0
            pv = 1.0 - risk
            action_p = 1.0 - fp if fp is not None else np.ones(len(raw))
            flagged = risk > 0.5
        if hit_any.any():
            risk, flagged = 1.0, True
            if not self.fitted.calibrated:
                pv = 0.0
        suspicious = hit_any | (action_p <= p.false_alarm)
        return Eval(np.asarray(chunk, dtype=np.float64), f, raw, channels, key, float(mu), count, centered,
                    float(pv), float(risk), hits, suspicious, bool(flagged))

    def _trace(self, step: int, ev: Eval, action: str) -> None:
        if len(self.trace) >= TRACE_LIMIT:
            self.trace_dropped += 1
            return
        i = ev.worst
        self.trace.append({"step": step, "key": ev.key, "raw": num(ev.raw[i]), "mean_before": num(ev.mean_before),
                           "count": ev.count, "centered": num(ev.centered[i]), "p": num(ev.p, 6), "action": action})

    def _review(self, chunk: np.ndarray, obs: Observation, requery: Requery) -> np.ndarray:
        p, sw = self.params, self.sw
        step = int(obs.step)
        self.reviewed += 1
        if self.workspace is None:
            self.workspace = Workspace.around(obs.proprio[:3])
        if sw.clip_only:
            return self._clip_only(chunk, step)
        if sw.always_vote:
            return self._vote_only(chunk, step, requery)
        key = context_key(p.context, self.task_id, phase_of(obs.proprio), step, p.bucket)
        self._key = key
        ev = self._evaluate(chunk, obs.proprio, key)
        self._raw = ev.raw
        if not sw.repair:  # record: score, remember the clean inputs, change nothing
            self.rec_chunks.append({"step": step, "proprio": vec(obs.proprio, 6), "actions": vec_rows(chunk),
                                    "executed": 0})
            self.flagged += int(ev.flagged)
            self._trace(step, ev, "record")
            return chunk
        if not ev.flagged:
            self._trace(step, ev, "pass")
            return chunk
        self.flagged += 1
        cands: list[Candidate] = []
        samples = [np.asarray(chunk, dtype=np.float64)]
        queries = 0
        refused = False
        search_log = None
        switch = None  # the gripper switch the received chunk commands, when only a gripper rule objects to it
        if self._gripper_rule_alone(ev):
            switch = switch_to(chunk, self.hist.grip)
            # The gripper rules alone are not enough evidence: a real switch that the channel postponed (a delay)
            # arrives late in a chunk and looks like a flip to the reversal rule. Re-draw first; when every
            # re-draw commands the gripper as the received chunk does, the command is the backbone's own and the
            # chunk runs as received (measured: action-delay lost 2 of 2 pairs to projections of real switches).
            # With no re-draw left in the budget the chunk also runs as received: without a second opinion a lone
            # gripper rule is not evidence enough to act (a deliberate trade, `tests/test_guard_gripper_evidence.py`).
            n = min(p.votes, self.budget.available(step))
            if n > 0:
                samples += [np.asarray(requery(), dtype=np.float64) for _ in range(n)]
                self.budget.spend(step, n)
                queries = n
            else:
                refused = True
                self.budget.refused += 1
            if all(same_gripper(chunk, s, self.hist.grip) for s in samples[1:]):
                why = ("kept: only a gripper rule objects, the heuristics find the chunk ordinary (p "
                       f"{ev.p:.3g} > false_alarm) and " + (f"all {n} re-draws command the gripper the same way"
                                                            if n > 0 else "no re-draw was possible (budget)"))
                return self._keep(step, ev, chunk, [], queries, why)
        # Cheapest first: the rule projection (free, exact for what the rules see), then re-query votes (cost
        # queries, recover what the channel corrupted), and the plan fallback only when no re-query was possible
        # (free but approximate: a chunk smoothed towards its own median looks more consistent than the backbone's
        # real plan, so it must not outbid a vote).
        if sw.project and ev.rule_hits.any():
            pj = project(ev.feats, self.hist, self.workspace, self.gripper_min, self.fitted.dwell, obs.proprio[:3])
            cands.append(self._candidate("project", "project", pj, obs.proprio, key, 0))
        if queries:  # the re-draws that disagreed with the chunk: candidates, and the vote's first round
            if p.repair == "vote" and sw.vote:
                self._vote_round(samples, queries, cands, obs.proprio, key, queries)
            else:
                cands += [self._candidate("sample", f"sample{j}", samples[j], obs.proprio, key, queries)
                          for j in range(1, len(samples))]
        best = min(cands, key=Candidate.order) if cands else None
        if p.repair != "vote" and self._want_more(ev, best):
            spent, found, search_log = self._search(chunk, obs.proprio, key, step, requery)
            queries += spent
            cands += found
            best = min(cands, key=Candidate.order) if cands else None
        elif sw.vote and self._want_more(ev, best):
            best, queries, out_of_budget = self._vote_more(ev, best, samples, cands, step, requery, obs.proprio, key,
                                                           queries)
            refused = refused or out_of_budget
        if sw.plan and p.repair == "vote" and self._want_more(ev, best) and queries == 0:
            base = best.ev if best is not None else ev
            planned = self._plan(base, obs.proprio, key)
            if planned is not None:
                cands.append(self._candidate("plan", f"plan({best.name})" if best is not None else "plan", planned,
                                             obs.proprio, key, queries))
        return self._decide(step, ev, chunk, cands, switch, queries, refused, search_log)

    def _vote_more(self, ev: Eval, best: Candidate | None, samples: list[np.ndarray], cands: list[Candidate],
                   step: int, requery: Requery, proprio: np.ndarray, key: str,
                   queries: int) -> tuple[Candidate | None, int, bool]:
        """Vote rounds of `votes` re-draws while the best candidate is not good enough and the budget allows:
        (best candidate, queries spent so far, whether the budget refused a round)."""
        p = self.params
        while self._want_more(ev, best):
            n = min(p.votes, self.budget.available(step))
            if n <= 0:
                self.budget.refused += 1
                return best, queries, True
            for _ in range(n):
                samples.append(np.asarray(requery(), dtype=np.float64))
            self.budget.spend(step, n)
            queries += n
            self._vote_round(samples, n, cands, proprio, key, queries)
            best = min(cands, key=Candidate.order)
        return best, queries, False

    def _decide(self, step: int, ev: Eval, chunk: np.ndarray, cands: list[Candidate], switch: Any, queries: int,
                refused: bool, search_log: dict[str, Any] | None) -> np.ndarray:
        """The chosen repair when it lowers the risk enough and changes something, else the chunk as received;
        either way its decision record."""
        p = self.params
        eligible, confirmed = self._confirmed_switch(cands, switch)
        chosen = self._choose(ev, eligible)
        accepted = chosen is not None
        out = chosen.ev.chunk if chosen is not None else chunk
        changed = changed_rows(chunk, out)
        if accepted and not changed:
            accepted, chosen = False, None
            out = chunk
        if accepted:
            assert chosen is not None
            self._intervened(step, chosen.kind, len(changed))
            self.repairs.append([step, num(ev.risk, 6), num(chosen.ev.risk, 6), queries])
            why = (f"risk {ev.risk:.3f} -> {chosen.ev.risk:.3f} with {chosen.name} "
                   f"(reduction >= {p.risk_threshold}, {queries} extra queries)" + confirmed)
        else:
            best = min(eligible, key=Candidate.order) if eligible else None
            if best is None:
                why = "kept: no repair candidate"
            else:
                why = (f"kept: best candidate {best.name} lowers risk by {ev.risk - best.ev.risk:.3f} "
                       f"< {p.risk_threshold}" + ("; re-query budget exhausted" if refused else "") + confirmed)
            return self._keep(step, ev, chunk, cands, queries, why, search_log)
        self._record(step, ev, chunk, out, changed, chosen, cands, queries, why, search_log)
        return out

    def _keep(self, step: int, ev: Eval, chunk: np.ndarray, cands: list[Candidate], queries: int, why: str,
              search_log: dict[str, Any] | None = None) -> np.ndarray:
        """A flagged chunk left as received, and its decision record."""
        self.kept_flagged += 1
        self._record(step, ev, chunk, chunk, [], None, cands, queries, why, search_log)
        return chunk

    def _record(self, step: int, ev: Eval, chunk: np.ndarray, out: np.ndarray, changed: list[int],
                chosen: Candidate | None, cands: list[Candidate], queries: int, why: str,
                search_log: dict[str, Any] | None) -> None:
        """The decision record of a flagged chunk: repaired (`chosen`) or kept (None)."""
        self._trace(step, ev, "kept" if chosen is None else "repair")
        self._log({
            "step": step,
            "kind": "chunk",
            "received": ev.summary(),
            "candidates": [{"name": c.name, "queries": c.queries, **brief(c.ev)} for c in cands],
            "chosen": chosen.name if chosen is not None else "received",
            "accepted": chosen is not None,
            "rho_before": num(ev.risk, 6),
            "rho_after": num(chosen.ev.risk, 6) if chosen is not None else None,
            # a hard rule sets rho to 1 whatever the risk model says: the record says which decided rho_before
            "risk_source": self.risk_source + ("; rho_before 1: a hard rule fails" if ev.rule_hits.any() else ""),
            "why": why,
            "changed": change_log(chunk, out, changed),
            "extra_queries": queries,
            **({"search": search_log} if search_log else {}),
        })

    def _confirmed_switch(self, cands: list[Candidate], switch: float | None) -> tuple[list[Candidate], str]:
        """The candidates a repair may choose from, and a note for the decision record.

        On the gripper-evidence path (`switch` set: only a gripper rule objects to a chunk that switches the
        gripper), a re-draw that passes every rule and switches the gripper the same way confirms the switch as
        the backbone's own: the rule objected to when it came (an action-drop that held action 0 moves the
        expert's close to action 1, a late switch for the strict rule), not to whether. Then only candidates that
        keep the switch compete. A projection that removes it invents a plan the backbone never proposed, and its
        lower risk is the rule's view alone (measured: action-drop@3 lost task 6, init 1 to a projection that held
        the gripper open 8 steps, over a clean re-draw)."""
        if switch is None:
            return cands, ""
        keeps = [switch_to(c.ev.chunk, self.hist.grip) == switch for c in cands]
        confirming = [c.name for c, k in zip(cands, keeps)
                      if k and c.name.startswith("sample") and not c.ev.rule_hits.any()]
        if not confirming:
            return cands, ""
        eligible = [c for c, k in zip(cands, keeps) if k]
        left_out = [c.name for c, k in zip(cands, keeps) if not k]
        return eligible, (f"; the gripper switch is confirmed by rule-clean re-draw {confirming[0]}"
                          + (f", so {', '.join(left_out)} (no switch) could not be chosen" if left_out else ""))

    def _gripper_rule_alone(self, ev: Eval) -> bool:
        """Flagged only because a gripper-reversal rule fails, on a chunk the calibrated heuristics call ordinary
        (its clean p-value, rule penalty included, above `false_alarm`)."""
        hits = ev.rule_hits.any(axis=0)
        return bool(self.sw.heuristic and self.fitted.calibrated and ev.p > self.params.false_alarm
                    and hits[REVERSAL] and not np.delete(hits, REVERSAL).any())

    def _vote_round(self, samples: list[np.ndarray], n: int, cands: list[Candidate], proprio: np.ndarray, key: str,
                    queries: int) -> None:
        """Candidates from the last `n` samples, their vote with the received chunk, and the vote projected."""
        for j in range(len(samples) - n, len(samples)):
            cands.append(self._candidate("sample", f"sample{j}", samples[j], proprio, key, queries))
        voted = self._candidate("vote", f"vote{len(samples)}", vote(samples), proprio, key, queries)
        cands.append(voted)
        vev = voted.ev
        if self.sw.project and vev.rule_hits.any():
            pj = project(vev.feats, self.hist, self.workspace, self.gripper_min, self.fitted.dwell, proprio[:3])
            cands.append(self._candidate("vote", f"vote{len(samples)}+project", pj, proprio, key, queries))

    def _search(self, chunk: np.ndarray, proprio: np.ndarray, key: str, step: int,
                requery: Requery) -> tuple[int, list[Candidate], dict[str, Any]]:
        """A search repair (`repair=` other than vote) within the step's query budget and `max_evals` evaluations."""
        p = self.params
        safe = lambda c: admissible(c, self.hist.grip, self.gripper_min)  # noqa: E731

        def score(c: np.ndarray) -> tuple[tuple[float, float], Eval]:
            ev = self._evaluate(c, proprio, key)
            return (round(ev.risk, 9), -float(np.mean(ev.centered))), ev

        budget = SearchBudget(calls=self.budget.available(step), evals=p.max_evals)
        search = Search(safe(chunk), requery, score, safe, budget,
                        keyed_generator("rcrm-search", *self.episode_key, step))
        run_search(p.repair, search)
        if budget.spent_calls:
            self.budget.spend(step, budget.spent_calls)
        ranked = sorted(search.proposals, key=lambda pr: pr.score)[:3]
        found = [Candidate(p.repair, pr.name, pr.payload, budget.spent_calls) for pr in ranked]  # type: ignore[arg-type]
        log = {"strategy": p.repair, "backbone_calls": budget.spent_calls, "evaluations": budget.spent_evals,
               "budget": {"calls": budget.calls, "evals": budget.evals}}
        return budget.spent_calls, found, log

    def _candidate(self, kind: str, name: str, chunk: np.ndarray, proprio: np.ndarray, key: str,
                   queries: int) -> Candidate:
        """A repair's proposal, made admissible (finite, inside the bounds, a valid gripper command), then scored."""
        safe = admissible(chunk, self.hist.grip, self.gripper_min)
        return Candidate(kind, name, self._evaluate(safe, proprio, key), queries)

    def _plan(self, base: Eval, proprio: np.ndarray, key: str) -> np.ndarray | None:
        """Fall back to the consistent part of a chunk: its suspicious actions replaced by the median of the rest."""
        p = self.params
        planned = plan_fallback(base.feats, base.suspicious)
        if planned is None:
            return None
        pev = self._evaluate(admissible(planned, self.hist.grip, self.gripper_min), proprio, key)
        if self.sw.project and pev.rule_hits.any():
            return project(pev.feats, self.hist, self.workspace, self.gripper_min, self.fitted.dwell, proprio[:3])
        return pev.chunk

    def _want_more(self, ev: Eval, best: Candidate | None) -> bool:
        """Another repair step while no candidate looks clean (the budget bounds how many)."""
        return best is None or best.ev.flagged

    def _choose(self, ev: Eval, cands: list[Candidate]) -> Candidate | None:
        """The lowest-risk candidate (then the cheapest), if it lowers the risk by at least `risk_threshold`."""
        if not cands:
            return None
        best = min(cands, key=Candidate.order)
        if ev.risk - best.ev.risk >= self.params.risk_threshold - 1e-9:
            return best
        return None

    def _check_action(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        """Rules once more against the actual state just before `env.step` (single action: no reversal test)."""
        p = self.params
        if self.workspace is None:
            self.workspace = Workspace.around(obs.proprio[:3])
        f = compute(action[None, :], self.hist, obs.proprio, self.workspace, self.gripper_min, 0,
                    bounds_tol=self.fitted.bounds_tol)
        hits = f.rule[0] > EPS
        if not hits.any():
            return action
        fixed = admissible(project(f, self.hist, self.workspace, self.gripper_min, 0, obs.proprio[:3]), self.hist.grip,
                           self.gripper_min)[0]
        step = int(obs.step)
        self._intervened(step, "action", 1)
        self._log({
            "step": step,
            "kind": "action",
            "rules": [name for j, name in enumerate(RULES) if hits[j]],
            "violation": {name: num(f.rule[0, j]) for j, name in enumerate(RULES) if hits[j]},
            "chosen": "project",
            "accepted": True,
            "why": "a rule fails against the state at execution: " + ", ".join(n for j, n in enumerate(RULES) if hits[j]),
            "changed": [{"i": 0, "before": vec(action), "after": vec(fixed)}],
            "extra_queries": 0,
        })
        return fixed

    def _clip_only(self, chunk: np.ndarray, step: int) -> np.ndarray:
        """Per-action projection onto the action box: non-finite -> 0 (gripper: previous), clip, gripper sign."""
        a = np.array(chunk, dtype=np.float64)
        prev = self.hist.grip
        for i in range(len(a)):
            g = a[i, 6]
            a[i, :6] = np.where(np.isfinite(a[i, :6]), np.clip(a[i, :6], -1.0, 1.0), 0.0)
            a[i, 6] = prev if (not np.isfinite(g) or g == 0) else (1.0 if g > 0 else -1.0)
            prev = a[i, 6]
        changed = changed_rows(chunk, a)
        if not changed:
            return chunk
        self._intervened(step, "clip", len(changed))
        self._log({"step": step, "kind": "chunk", "chosen": "clip", "accepted": True, "why": "clip-only projection",
                   "changed": change_log(chunk, a, changed),
                   "extra_queries": 0})
        return a

    def _vote_only(self, chunk: np.ndarray, step: int, requery: Requery) -> np.ndarray:
        """RoboMonkey-style baseline: re-query at every backbone query (within budget) and vote; no scoring."""
        n = min(self.params.votes, self.budget.available(step))
        if n <= 0:
            self.budget.refused += 1
            return chunk
        samples = [np.asarray(chunk, dtype=np.float64)] + [np.asarray(requery(), dtype=np.float64) for _ in range(n)]
        self.budget.spend(step, n)
        out = admissible(vote(samples), self.hist.grip, self.gripper_min)
        changed = changed_rows(chunk, out)
        if not changed:
            return chunk
        self._intervened(step, "vote", len(changed))
        self._log({"step": step, "kind": "chunk", "chosen": f"vote{len(samples)}", "accepted": True,
                   "why": "requery-only: vote over every query", "extra_queries": n,
                   "changed": change_log(chunk, out, changed)})
        return out
