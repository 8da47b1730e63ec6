"""Process labels: the raw return of every transition and its context-centered label (the seed paper's labels).

raw    G = gamma ** steps_to_end * R, with R = 1 for a successful episode and 0 for a failure: the terminal outcome,
       discounted by how far the decision was from it (a decision right before a success earns most);
label  G - mu_c, with mu_c the running mean of G in the transition's context c *before* this transition is added
       (the snapshot `mean_before`, `count_before` is stored with it), so a label says how much better this
       decision did than the decisions seen so far in the same context.

Transitions are labelled in collection order (round, episode, step): the same data always gives the same labels.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from harness.plugins.rcrm.centering import ContextCenter
from harness.plugins.rcrm.rest.transitions import Transition

DEFAULT_GAMMA = 0.99


@dataclass(frozen=True)
class Labelled:
    transition: Transition
    raw: float
    centered: float
    mean_before: float
    count_before: int


def process_return(success: bool, steps_to_end: int, gamma: float = DEFAULT_GAMMA) -> float:
    if not 0 < gamma <= 1:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    if steps_to_end < 0:
        raise ValueError(f"steps_to_end must be >= 0, got {steps_to_end}")
    return float(gamma**steps_to_end) if success else 0.0


def collection_order(t: Transition) -> tuple[int, str, int]:
    return (t.round, t.episode, t.step)


def label(transitions: Iterable[Transition], gamma: float = DEFAULT_GAMMA,
          center: ContextCenter | None = None) -> list[Labelled]:
    """Labels in collection order; `center` carries context statistics over from earlier rounds (updated here)."""
    center = center if center is not None else ContextCenter()
    out = []
    for t in sorted(transitions, key=collection_order):
        raw = process_return(t.success, t.steps_to_end, gamma)
        snap = center.center(t.context, raw)  # mean and count before the update
        center.update(t.context, raw)
        out.append(Labelled(t, raw, snap.centered, snap.mean_before, snap.count))
    return out
