"""The non-inferiority verdict in words: what `check` prints and the run index shows beside each run."""

from __future__ import annotations

from typing import Any

CLEAN = "none"  # the clean condition's stress id, the one `check` judges
VERDICT_WORDS = {"shown": "NON-INFERIOR", "regression": "REGRESSION", "inconclusive": "INCONCLUSIVE"}


def verdict_line(ni: dict[str, Any], condition: str = CLEAN, runs: int = 1) -> str:
    """The one line a person reads: verdict, difference and interval in points, discordant counts, what would decide."""
    margin_pp = 100 * ni["margin"]
    pooled = f" from {runs} runs" if runs > 1 else ""
    head = (f"{VERDICT_WORDS[ni['verdict']]} ({condition}, {ni['pairs']} pairs{pooled}; "
            f"{ni['guarded_only']} guarded-only, {ni['unguarded_only']} unguarded-only): guarded - unguarded = "
            f"{100 * ni['difference']:+.1f} pp, {int(round(100 * ni['confidence']))}% {ni['interval_method']} "
            f"interval [{100 * ni['lower']:+.1f}, {100 * ni['upper']:+.1f}] pp")
    if ni["verdict"] == "shown":
        return f"{head}; lower bound > -{margin_pp:.1f} pp: non-inferiority shown at margin {margin_pp:.1f} pp"
    if ni["verdict"] == "regression":
        if ni["difference"] <= -ni["margin"]:
            why = f"the difference is at or below -{margin_pp:.1f} pp"
        else:
            why = "guarded significantly worse"
        return (f"{head}; {why} (exact McNemar one-sided p = {ni['p_guarded_worse']:.3g}): regression")
    need = ni.get("pairs_needed")
    plan = (f"at this discordance about {need} pairs would show non-inferiority at {margin_pp:.1f} pp"
            if need else f"no run size at this discordance would show {margin_pp:.1f} pp")
    return (f"{head}; lower bound <= -{margin_pp:.1f} pp and no significant regression (exact McNemar one-sided "
            f"p = {ni['p_guarded_worse']:.3g}): inconclusive; {plan}")
