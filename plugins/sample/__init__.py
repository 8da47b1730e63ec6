"""The sample-and-verify guard (`--guard sample`), in small modules:

- `proposals.py`: K candidate chunks at a query (policy re-queries, keyed Gaussian perturbations, their mix) and
  their spread;
- `selectors.py`: the selector interface, `QueryContext`, and the selectors by name (first, random, expert,
  verifier);
- `expert.py`: the privileged label, the scripted expert re-planning from the state the policy reached;
- `dump.py`: the per-episode .npz of queries, candidates and labels a verifier trains from;
- `guard.py`: the guard class;
- `verifier.py` (the `verifier` selector), `verifier_model.py` (network, model file, load checks),
  `verifier_train.py`, `verifier_data.py`, `verifier_fit.py`, `verifier_card.py`, `verifier_command.py`
  (`rcrm-harness verifier train`): the learned verifier.
"""

from harness.plugins.sample.guard import SampleGuard

__all__ = ["SampleGuard"]
