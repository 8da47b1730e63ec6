"""Transitions from a collection run: the guarded records of a run made with RCRM-Guard's `record` variant, whose
reports hold every query's inputs (step, proprio, the chunk as received, how many of its actions ran).

Each executed action becomes a transition: the neural channel's feature row for it (replayed through the guard's
own feature code, `harness.plugins.rcrm.calibration`), the first-order predicted next state V(s') is read at, the
context key the guard would use, and how far the episode then was from its end.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.plugins.rcrm.calibration import _episode_features
from harness.plugins.rcrm.centering import context_key
from harness.plugins.rcrm.channels import neural_inputs
from harness.plugins.rcrm.features import next_states, phase_of
from harness.plugins.rcrm.params import RcrmParams
from harness.plugins.rcrm.rest.transitions import Transition


def episode_id(record: Any) -> str:
    return f"{record.pair_key}|{record.arm}"


def transitions_of(records: list[Any], round_: int, params: RcrmParams | None = None) -> tuple[list[Transition], dict[str, bool]]:
    """(transitions, complete) from guarded records; `complete[episode]` is False when its decision log is missing."""
    p = params or RcrmParams()
    out: list[Transition] = []
    complete: dict[str, bool] = {}
    for r in records:
        if r.arm != "guarded":
            continue
        ep = episode_id(r)
        chunks = ((r.guard_report or {}).get("calibration") or {}).get("chunks")
        complete[ep] = chunks is not None
        if not chunks:
            # the episode still counts for the filter (an error, a truncated log) but has no transitions
            if r.error is not None:
                out.append(Transition(round_, ep, 0, "*|*|*", np.zeros(0), np.zeros(0), 0, False, True))
            continue
        replay: dict[str, Any] = {"chunks": chunks}
        for ch, f in _episode_features(replay, None, p.gripper_min, p.gripper_dwell):
            n = int(ch["executed"])
            if n == 0:
                continue
            proprio = np.asarray(ch["proprio"], dtype=np.float64)
            key = context_key(p.context, r.task_id, phase_of(proprio), int(ch["step"]), p.bucket)
            feats = neural_inputs(f)[:n]
            nexts = next_states(np.clip(np.nan_to_num(f.actions), -1, 1), proprio)[:n]
            for i in range(n):
                step = int(ch["step"]) + i
                out.append(Transition(round_, ep, step, key, feats[i], nexts[i], max(0, r.steps - step - 1),
                                      bool(r.success), r.error is not None))
    return out, complete
