"""The `verifier` selector of the sample guard: the learned verifier (`verifier_model`) picks one of K candidates.

    rcrm-harness run ... --guard sample --guard-opt selector=verifier --guard-opt path=verifier.pt

It reads what a deployed guard has (both cameras, the proprio, the instruction, the candidates), never the
simulator: not privileged. The sample guard imports this module when `selector=verifier` is asked for and calls
`check_options` in the parent (the model file is loaded and its role and inputs checked before anything is
written) and `make_selector` once per worker.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.backbone import CAMERAS
from harness.errors import UsageError
from harness.plugins.sample.selectors import QueryContext, SelectorOptions
from harness.plugins.sample.verifier_data import file_sha256
from harness.plugins.sample.verifier_model import Verifier, load_verifier


def _load(options: SelectorOptions) -> Verifier:
    if not options.path:
        raise UsageError("selector verifier needs its model file: --guard-opt path=MODEL "
                         "(train one with `rcrm-harness verifier train`)")
    # the guard hands the selector both cameras and the 8-D proprio: a model that reads anything else cannot run
    return load_verifier(options.path, cameras=CAMERAS, proprio_dim=8)


class VerifierSelector:
    """The candidate with the highest learned score (the first of equal ones); `last_scores` holds the query's
    centered scores for the guard's report."""

    name = "verifier"
    privileged = False
    needs_images = True

    def __init__(self, model: Verifier) -> None:
        self.model = model
        self.last_scores: np.ndarray | None = None

    def choose(self, ctx: QueryContext, candidates: np.ndarray, rng: np.random.Generator, obs: Any) -> int:
        scores = self.model.score(ctx.images, ctx.proprio, ctx.instruction, candidates)
        self.last_scores = scores
        return int(np.argmax(scores))


def check_options(options: SelectorOptions) -> None:
    _load(options)


def input_files(options: SelectorOptions) -> dict[str, dict[str, Any]]:
    """The model file, by sha256 and the weights digest it declares (for the run's manifest)."""
    model = _load(options)
    return {"verifier": {"path": options.path, "sha256": file_sha256(options.path),
                         "weights_digest": model.meta.get("weights_digest")}}


def make_selector(options: SelectorOptions) -> VerifierSelector:
    # torch's thread count is left as the worker set it: a backbone in the same process (ACT) runs on it too
    return VerifierSelector(_load(options))
