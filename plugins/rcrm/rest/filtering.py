"""Which trajectories the ReST loop learns from, said exactly and recorded with every model.

The seed paper keeps "high-quality" search trajectories. Here high quality is a property of the *data*, not of the
outcome (a failure predictor needs failures): an episode is kept when
- it ended as the policy played it, not in an exception (`drop_errors`): a crashed worker says nothing about states;
- it has at least `min_decisions` logged decisions, and its decision log is complete (`complete_log`): every executed
  chunk has its features, so no label is attached to a guessed state.
Outcome balance is optional (`max_success_share`): when successes dominate, the most recent successful episodes
beyond that share are dropped (deterministically), so a failure predictor sees enough failures.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import asdict, dataclass
from typing import Any

from harness.plugins.rcrm.rest.transitions import Transition


@dataclass(frozen=True)
class TrajectoryFilter:
    drop_errors: bool = True
    min_decisions: int = 1
    max_success_share: float | None = None

    def describe(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class FilterResult:
    kept: list[Transition]
    dropped: dict[str, str]  # episode -> reason

    @property
    def kept_episodes(self) -> list[str]:
        return sorted({t.episode for t in self.kept})


def apply_filter(transitions: list[Transition], rule: TrajectoryFilter,
                 complete: dict[str, bool] | None = None) -> FilterResult:
    """Keep the transitions of the episodes the rule keeps; `complete[episode]` is False for a truncated log."""
    by_episode: dict[str, list[Transition]] = defaultdict(list)
    for t in transitions:
        by_episode[t.episode].append(t)
    dropped: dict[str, str] = {}
    for ep, ts in sorted(by_episode.items()):
        if rule.drop_errors and any(t.error for t in ts):
            dropped[ep] = "ended in an error"
        elif complete is not None and not complete.get(ep, True):
            dropped[ep] = "incomplete decision log"
        elif len(ts) < rule.min_decisions:
            dropped[ep] = f"{len(ts)} decision(s) < min_decisions {rule.min_decisions}"
    if rule.max_success_share is not None:
        alive = [ep for ep in sorted(by_episode) if ep not in dropped]
        wins = [ep for ep in alive if by_episode[ep][0].success]
        losses = len(alive) - len(wins)
        share = rule.max_success_share
        allowed = len(wins) if share >= 1 else int(share * losses / (1 - share)) if losses else len(wins)
        order = sorted(wins, key=lambda ep: (by_episode[ep][0].round, ep))
        for ep in order[allowed:]:
            dropped[ep] = f"successes beyond max_success_share {share}"
    kept = [t for t in transitions if t.episode not in dropped]
    return FilterResult(kept, dropped)
