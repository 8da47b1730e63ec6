"""RCRM-Guard (the seed paper's reward-centered, risk-calibrated verifier), in small modules:

- `features.py`: per-action rule and heuristic features of a chunk;
- `channels.py`: the reward center R_C and its channels (rule, heuristic, neural, value);
- `mlp.py`: the optional learned models (a NumPy MLP and its `.npz` format, or `module:factory`);
- `centering.py`: contextual centering (running mean before the update, per context key);
- `calibration.py`: clean-episode calibration, conformal p-values, risk;
- `repair.py`: repair candidates (project, plan, vote) and the cost budget;
- `audit.py`: candidate evaluations, the JSON-safe pieces of decision records, and the evidence a record keeps;
- `rederive.py`: `rcrm-harness audit`: every repair's risk recomputed from a record's evidence;
- `guard.py`: the guard class;
- `params.py`: the options and the variants.
"""

from harness.plugins.rcrm.guard import RcrmGuard

__all__ = ["RcrmGuard"]
