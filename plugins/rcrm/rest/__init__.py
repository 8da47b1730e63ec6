"""Reward-centered ReST for RCRM-Guard's learned channels (the seed paper's loop), built from the harness's own runs.

    collect -> filter -> label -> fit -> reconnect, for R rounds

- collect: ordinary runs (records, resume, workers) on init sources disjoint from the official evaluation, with the
  guard recording every decision (its features and predicted next state per executed chunk);
- filter (`filtering.py`): an explicit, recorded rule for which trajectories are kept;
- label (`labels.py`): every transition gets the raw process return from its episode's terminal outcome, and a
  context-centered label computed with the running context statistics *before* the update (the snapshot is kept);
- fit (`fitting.py`): the value channel V(s') on the labels and a failure predictor (the `neural` channel) whose
  probabilities are calibrated on held-out episodes (Platt scaling folded into the saved MLP), with a model card;
- reconnect: the next round's guard loads them (`--guard-opt value=... neural=...`).

This package holds the labelling, filtering and fitting, which are pure functions of transitions and are tested on
hand-made and generated data; the loop's collection runs through the ordinary runner.
"""
