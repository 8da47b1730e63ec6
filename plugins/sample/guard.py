"""`--guard sample`: sample K candidate chunks at each query, execute the one a selector picks.

With `selector=first` it executes the delivered chunk (the identity verifier: a guarded arm equal in actions and
outcomes to the unguarded one, whatever the proposals); `random` is the equal-budget control; `expert` is the
privileged ceiling (the candidate closest to the scripted expert's plan from this state); `last` executes the last
candidate (with `mix` at sigma 0, the vote of the policy chunks: a fixed rule); `rollout` is the consequence
ceiling (privileged: it simulates each candidate forward from a snapshot, `harness.plugins.sample.rollout`);
`verifier` is the learned selector.
Each query's decision record holds the candidates' spread, the index chosen, the selector's scores of the candidates
where it has them (the verifier's) and, where the expert labels (selector `expert` or `label=expert`), each
candidate's distance to the expert's chunk.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.backbone import CAMERAS, EpisodeContext, Observation
from harness.errors import UsageError
from harness.interfaces.guard import Guard, Requery
from harness.plugins.sample.dump import EpisodeDump
from harness.plugins.sample.proposals import PROPOSALS, propose, spread
from harness.plugins.sample.rollout import Simulator, consequences
from harness.plugins.sample.selectors import SELECTORS, QueryContext, SelectorOptions, chunk_distances
from harness.interfaces.params import param
from harness.infra.rng import keyed_generator

LABELS = ("none", "expert", "rollout")


@dataclass(frozen=True)
class SampleParams:
    k: int = param(4, lo=1, hi=64, help="candidate chunks per query (candidate 0: the delivered chunk)")
    proposal: str = param("perturb", choices=PROPOSALS,
                          help="policy: re-queries (fresh samples of a stochastic backbone); perturb: Gaussian "
                          "perturbations of the arm axes at every step; shift: one Gaussian offset of the arm axes per candidate "
                          "chunk; mix: `samples` policy chunks, the rest perturbed around "
                          "their mean, gripper by majority vote (sigma=0, k=samples+1: the mean itself)")
    sigma: float = param(0.1, lo=0.0, hi=2.0, help="std of the perturbation of arm axes 0-5 (actions in [-1, 1])")
    samples: int = param(2, lo=1, hi=64, help="mix: how many of the K candidates are policy chunks")
    selector: str = param("first", choices=tuple(SELECTORS),
                          help="first (the delivered chunk), random (equal-budget control), last (the last "
                          "candidate: with mix at sigma=0, the vote), expert (privileged ceiling: nearest the "
                          "expert's chunk), rollout (privileged ceiling: the first candidate whose simulation "
                          "succeeds), verifier (learned; needs path)")
    path: str = param("", help="the selector's model file (selector verifier)")
    label: str = param("none", choices=LABELS, help="expert: label every query with the scripted expert's chunk "
                       "and each candidate's distance to it; rollout: with each candidate's simulated outcome, "
                       "while `rollouts` lasts (both privileged)")
    rollouts: int = param(48, lo=1, hi=100000, help="selector rollout or label rollout: the most simulations per "
                          "episode (then candidate 0, or no label)")
    dump: str = param("", help="folder for one .npz per episode of every query's context, candidates and labels "
                      "(training data of a verifier); empty: none")


def _reads_simulator(params: SampleParams) -> bool:
    """Whether the guard reads the simulator: a privileged selector, or any label (the expert's, the simulator's)."""
    return SELECTORS[params.selector].privileged or params.label != "none"


def _asks_expert(params: SampleParams) -> bool:
    return SELECTORS[params.selector].expert or params.label == "expert"


class SampleGuard(Guard):
    name = "sample"
    version = "1.0"
    summary = "sample K candidate chunks (policy samples or perturbations), execute the one a selector picks"
    privileged_when = "selector=expert, selector=rollout, label=expert or label=rollout"
    Params = SampleParams

    @classmethod
    def declares_privileged(cls, params: SampleParams) -> bool:
        return _reads_simulator(params)

    @classmethod
    def check_params(cls, params: SampleParams, calibration: str | None) -> None:
        if params.proposal == "mix" and params.samples > params.k:
            raise UsageError(f"guard sample: samples={params.samples} exceeds k={params.k}; give samples <= k")
        if params.proposal == "mix" and params.sigma == 0 and params.k > params.samples:
            # sigma=0: the candidate after the policy chunks is their mean, gripper by majority vote (a vote, not a
            # perturbation); more than one such candidate would be copies, and the mean of one chunk is that chunk.
            if params.samples < 2 or params.k != params.samples + 1:
                raise UsageError(f"guard sample: mix with sigma=0 adds one candidate, the mean of the policy chunks; "
                                 f"give samples >= 2 and k = samples + 1 (here k={params.k}, "
                                 f"samples={params.samples})")
        elif params.proposal != "policy" and params.k > 1 and params.sigma == 0:
            raise UsageError("guard sample: sigma=0 makes every perturbation the delivered chunk; give sigma > 0")
        if params.label == "rollout" and params.selector == "rollout":
            raise UsageError("guard sample: label=rollout with selector=rollout would simulate every candidate twice; "
                             "the rollout selector's decisions already list what it simulated")
        entry = SELECTORS[params.selector]
        if entry.check is not None:
            entry.check(SelectorOptions(path=params.path))

    @classmethod
    def input_files(cls, params: SampleParams, calibration: str | None) -> dict[str, dict[str, Any]]:
        entry = SELECTORS[params.selector]
        return {} if entry.files is None else entry.files(SelectorOptions(path=params.path))

    @classmethod
    def record_label(cls, params: SampleParams) -> str:
        label = f"{cls.name}:{params.selector}:k{params.k}:{params.proposal}"
        if params.proposal != "policy":
            label += f":sigma{params.sigma:g}"
        return label + (":privileged" if _reads_simulator(params) else "")

    def __init__(self, params: SampleParams) -> None:
        super().__init__(params)
        self.privileged = _reads_simulator(params)
        self.expert = None
        self.selector = None
        self.cameras: tuple[str, ...] = ()
        self.context: EpisodeContext | None = None
        self.instruction = ""
        self.decisions: list[dict[str, Any]] = []
        self.episode_dump: EpisodeDump | None = None
        self.backbone: Any = None
        self.simulator: Any = None  # label=rollout

    def attach_backbone(self, backbone: Any) -> None:
        self.backbone = backbone

    def load(self, calibration_path: str | None) -> None:
        if _asks_expert(self.params):
            from harness.plugins.sample.expert import ExpertLabeller

            self.expert = ExpertLabeller()
        self.selector = SELECTORS[self.params.selector].make(SelectorOptions(path=self.params.path,
                                                                             expert=self.expert,
                                                                             budget=self.params.rollouts))
        if self.params.label == "rollout":
            self.simulator = Simulator(self.params.rollouts)
        if self.params.dump or getattr(self.selector, "needs_images", True):
            self.cameras = CAMERAS

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self.context = context
        self.instruction = instruction
        self.decisions = []
        if self.expert is not None:
            self.expert.reset(instruction, context)
        bind = getattr(self.selector, "bind", None)
        if bind is not None:
            bind(self.backbone, context)
        if self.simulator is not None:
            self.simulator.bind(self.backbone, context)
        self.episode_dump = None
        if self.params.dump:
            p = self.params
            meta = {"suite": context.suite, "task_id": context.task_id, "init_index": context.init_index,
                    "scene": str(context.scene), "seed": context.seed, "arm": context.arm,
                    "max_steps": context.max_steps, "k": p.k, "proposal": p.proposal, "sigma": p.sigma,
                    "selector": p.selector, "label": p.label}
            self.episode_dump = EpisodeDump(meta, instruction)

    def review(self, chunk: np.ndarray, obs: Observation, requery: Requery) -> np.ndarray:
        p, context = self.params, self.context
        assert context is not None and self.selector is not None
        candidates = propose(chunk, requery, kind=p.proposal, k=p.k, sigma=p.sigma, samples=p.samples,
                             context=context, step=obs.step)
        decision: dict[str, Any] = {"step": obs.step, "k": len(candidates), "spread": _rounded(spread(candidates))}
        label = None
        if self.expert is not None:
            label = self.expert.label(obs, candidates.shape[1])
            if label is None:
                decision["expert"] = f"expert could not plan: {self.expert.last_error}"
        distances = None if label is None else chunk_distances(candidates, label)
        consequence = None
        if self.simulator is not None and not self.simulator.spent:
            consequence = consequences(self.simulator, candidates, obs)
            decision["consequence"] = [None if np.isnan(c) else int(c) for c in consequence]
        ctx = QueryContext(images=dict(obs.images), proprio=np.asarray(obs.proprio), instruction=self.instruction,
                           step=obs.step)
        rng = keyed_generator(context.seed, context.suite, context.task_id, context.scene, "sample-select", obs.step)
        chosen = self.selector.choose(ctx, candidates, rng, obs)
        if isinstance(chosen, (bool, np.bool_)) or not isinstance(chosen, (int, np.integer)) or \
                not 0 <= int(chosen) < len(candidates):
            raise ValueError(f"selector {self.selector.name} chose {chosen!r}; expected an index in [0, "
                             f"{len(candidates)})")
        chosen = int(chosen)
        decision["chosen"] = chosen
        scores = getattr(self.selector, "last_scores", None)
        if scores is not None:
            decision["scores"] = [round(float(x), 4) for x in scores]
        detail = getattr(self.selector, "last_detail", None)
        if detail:
            decision.update(detail)
        if distances is not None:
            decision["distances"] = [round(float(d), 5) for d in distances]
            decision["action_error"] = round(float(distances[chosen]), 5)
        self.decisions.append(decision)
        if self.episode_dump is not None:
            self.episode_dump.add(images=obs.images, proprio=obs.proprio, step=obs.step, candidates=candidates,
                                  chosen=chosen, expert=label, distance=distances, consequence=consequence)
        return candidates[chosen]

    def before_execute(self, action: np.ndarray, obs: Observation) -> np.ndarray:
        if self.expert is not None:
            self.expert.advance(obs)
        return action

    def report(self) -> dict[str, Any]:
        decisions = self.decisions
        errors = [d["action_error"] for d in decisions if "action_error" in d]
        pairwise = [d["spread"]["pairwise"] for d in decisions]
        out: dict[str, Any] = {
            "selector": self.params.selector,
            "proposal": self.params.proposal,
            "k": self.params.k,
            "interventions": sum(1 for d in decisions if d["chosen"] != 0),
            "queries_reviewed": len(decisions),
            "mean_spread": round(float(np.mean(pairwise)), 5) if pairwise else None,
            "mean_action_error": round(float(np.mean(errors)), 5) if errors else None,
            "expert_unplanned": sum(1 for d in decisions if "expert" in d) if self.expert is not None else None,
            "decisions": decisions,
        }
        selector_report = getattr(self.selector, "report", None)
        if selector_report is not None:
            out["selector_report"] = selector_report()
        if self.simulator is not None:
            out["label_report"] = self.simulator.report()
        if self.episode_dump is not None:
            out["dump"] = self.episode_dump.write(self.params.dump)
        return out


def _rounded(s: dict[str, Any]) -> dict[str, Any]:
    return {"pairwise": round(s["pairwise"], 5), "axis_std": [round(x, 5) for x in s["axis_std"]]}
