"""ACT's latent drawn from its prior (`--backbone-opt latent=prior`), a proposal source for sample-and-verify.

At inference lerobot's ACT feeds its transformer the zero latent (the prior's mean); the decoder was trained on
latents the VAE encoder drew around the prior N(0, I), so a draw from the prior gives another chunk the policy
finds plausible. The draw enters where the zero vector does, as the input of the latent's projection
(`model.encoder_latent_input_proj`), through a forward pre-hook: lerobot's code is not changed.

Each draw comes from the counter-based generator keyed by (run seed, suite, task, scene, step, call), the call
counting the backbone's computations at that step (0: the loop's own query, 1, 2, ...: a guard's re-queries), so
the loop's chunk is the same in both arms of a pair.

`latent=requery` keeps lerobot's zero latent for the loop's own query (call 0) and draws from the prior only for a
guard's re-queries: the unguarded arm is then lerobot-eval's policy exactly, and the guard's extra candidates are
the policy's own alternative chunks.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.interfaces.backbone import EpisodeContext
from harness.infra.rng import keyed_generator

LATENT_CHOICES = ("zero", "prior", "requery")


class PriorLatent:
    """Holds the next latent and puts it in place of ACT's zero latent."""

    def __init__(self, model: Any, latent_dim: int, *, zero_first: bool = False) -> None:
        self.latent_dim = int(latent_dim)
        self.zero_first = zero_first  # latent=requery: the loop's own query (call 0) keeps the zero latent
        self.next: np.ndarray | None = None
        self._step: int | None = None
        self._call = 0
        self.handle = model.encoder_latent_input_proj.register_forward_pre_hook(self._replace)

    def reset(self) -> None:
        self._step, self._call, self.next = None, 0, None

    def draw(self, context: EpisodeContext, step: int) -> None:
        """The latent for the next computation of a chunk at `step`."""
        self._call = self._call + 1 if step == self._step else 0
        self._step = step
        rng = keyed_generator(context.seed, context.suite, context.task_id, context.scene, "act-latent", step,
                              self._call)
        draw = rng.standard_normal(self.latent_dim)  # drawn either way: a call's latent never depends on the mode
        self.next = None if self.zero_first and self._call == 0 else draw

    def _replace(self, module: Any, args: tuple[Any, ...]) -> tuple[Any, ...] | None:
        if self.next is None:
            return None
        import torch

        (zero,) = args
        z = torch.as_tensor(self.next, dtype=zero.dtype, device=zero.device)
        return (z.expand_as(zero).contiguous(),)
