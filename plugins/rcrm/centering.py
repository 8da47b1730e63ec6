"""Contextual centering: emit `R_C - mu_{c,k}`, with `mu_{c,k}` the running mean of raw totals in context c
*before* this update (the seed paper, "Contextual centering").

A context key names the task, the gripper phase read from the observation, and a step bucket
(`t3|closed|b2`). The running mean of each key starts from the calibration's clean mean for that key (weighted
as `prior_count` samples, so the episode's own actions can move it), falling back to coarser keys
(`*|closed|b2`, then `*|*|*`) for contexts the calibration never saw, and is updated with the raw total of every
action the channel delivered, as received (before any repair), as it is executed: the center follows what the
channel currently delivers, so a steady, harmless degradation (a little noise on every action) stops looking
unusual after a few chunks while a burst still stands out against it. (Updating with the repaired actions instead
would keep the center at the repaired level, and every received chunk would stay "unusual" for ever.) The state is
reset at every episode start, so an episode's decisions never depend on which episodes a worker ran before it.
"""

from __future__ import annotations

from dataclasses import dataclass


def context_key(parts: tuple[str, ...], task_id: int, phase: str, step: int, bucket: int) -> str:
    return "|".join(
        [
            f"t{task_id}" if "task" in parts else "*",
            phase if "phase" in parts else "*",
            f"b{step // bucket}" if "bucket" in parts else "*",
        ]
    )


def coarser(key: str) -> list[str]:
    """The key itself, then the fallbacks used for a prior: drop the task, then everything."""
    t, p, b = key.split("|")
    out = [key]
    for k in (f"*|{p}|{b}", "*|*|*"):
        if k not in out:
            out.append(k)
    return out


@dataclass(frozen=True)
class Centered:
    key: str
    raw: float
    mean_before: float
    count: int
    centered: float

    def as_dict(self) -> dict:
        return {"key": self.key, "raw": round(self.raw, 5), "mean_before": round(self.mean_before, 5),
                "count": self.count, "centered": round(self.centered, 5)}


class ContextCenter:
    """Per-key running means. `enabled=False` (the no-center ablation) emits the raw total unchanged."""

    def __init__(self, priors: dict[str, tuple[float, int]] | None = None, prior_count: int = 0,
                 enabled: bool = True) -> None:
        self.priors = priors or {}
        self.prior_count = prior_count
        self.enabled = enabled
        self.state: dict[str, tuple[float, int]] = {}

    def before(self, key: str) -> tuple[float, int]:
        """(mean, count) of the key as it stands before the next update."""
        if key in self.state:
            return self.state[key]
        if self.prior_count > 0:
            for k in coarser(key):
                if k in self.priors:
                    mean, n = self.priors[k]
                    return float(mean), int(min(n, self.prior_count))
        return 0.0, 0

    def center(self, key: str, raw: float) -> Centered:
        mean, count = self.before(key)
        mu = mean if self.enabled else 0.0
        return Centered(key, float(raw), float(mu), count, float(raw) - float(mu))

    def update(self, key: str, raw: float) -> None:
        mean, count = self.before(key)
        count += 1
        self.state[key] = (mean + (float(raw) - mean) / count, count)
