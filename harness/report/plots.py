"""The report's figures, as PNG bytes.

Figures are built with `matplotlib.figure.Figure` on the Agg canvas directly, never through `pyplot`: no global
backend switch, no figure registry that leaks memory across a long report, safe in worker processes.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

ARM_COLORS = {"unguarded": "#ff7f0e", "guarded": "#1f77b4"}  # matplotlib's tab:orange and tab:blue
ARM_MARKERS = {"unguarded": "s", "guarded": "o"}
DPI = 110


@dataclass(frozen=True)
class ForestRow:
    """One comparison: the paired difference with its interval (BCa where defined) and the percentile interval."""

    label: str
    difference: float
    low: float
    high: float
    pct_low: float
    pct_high: float
    note: str = ""


@dataclass(frozen=True)
class RatePoint:
    """A success rate with its Wilson interval at one x position (a task, or a severity)."""

    x: float
    rate: float
    low: float
    high: float


def _figure(figsize: tuple[float, float]) -> Figure:
    # matplotlib is imported on the first figure, not with the module: `check`, `compare` and `audit` load runs
    # through `harness.report` and draw nothing (the import costs about 1.5 s).
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def to_png(fig: Figure) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    return buf.getvalue()


def forest_plot(rows: Sequence[ForestRow], margin: float | None, title: str = "") -> bytes:
    """Paired difference per condition: point, preferred interval (thick), percentile interval (thin)."""
    n = max(len(rows), 1)
    fig = _figure((8.0, 1.0 + 0.42 * n))
    ax = fig.add_subplot()
    ys = list(range(len(rows)))[::-1]
    for y, row in zip(ys, rows):
        ax.hlines(y, row.pct_low, row.pct_high, color="#7f7f7f", linewidth=1.0)
        ax.hlines(y, row.low, row.high, color=ARM_COLORS["guarded"], linewidth=3.5)
        ax.plot([row.difference], [y], marker="D", color="black", markersize=6, zorder=3)
        if row.note:
            ax.annotate(row.note, (1.0, y), xycoords=("axes fraction", "data"), xytext=(6, 0),
                        textcoords="offset points", va="center", fontsize=8, color="#444444")
    ax.axvline(0.0, color="black", linewidth=0.8)
    if margin:
        ax.axvline(-margin, color="#d62728", linestyle="--", linewidth=1.0, label=f"-margin ({-margin:+.2f})")
        ax.legend(loc="lower left", fontsize=8, frameon=False)
    lo = min([r.pct_low for r in rows] + [r.low for r in rows] + [-(margin or 0.0), -0.05])
    hi = max([r.pct_high for r in rows] + [r.high for r in rows] + [0.05])
    pad = 0.05 * (hi - lo)
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_yticks(ys, [r.label for r in rows], fontsize=9)
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.set_xlabel("success rate difference, guarded - unguarded (thick: 95% BCa, thin: percentile)")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    return to_png(fig)


def task_success_plot(
    series: dict[str, Sequence[RatePoint]], task_labels: Sequence[str], title: str = ""
) -> bytes:
    """Success per task for each arm, with Wilson intervals; x positions are task indices into `task_labels`."""
    fig = _figure((max(4.5, 0.7 * len(task_labels) + 2.0), 3.2))
    ax = fig.add_subplot()
    arms = list(series)
    width = 0.18
    for i, arm in enumerate(arms):
        offset = (i - (len(arms) - 1) / 2) * 2 * width
        pts = series[arm]
        xs = [p.x + offset for p in pts]
        ax.errorbar(xs, [p.rate for p in pts],
                    yerr=[[p.rate - p.low for p in pts], [p.high - p.rate for p in pts]],
                    fmt=ARM_MARKERS.get(arm, "o"), color=ARM_COLORS.get(arm, "black"), capsize=3, label=arm)
    ax.set_xticks(range(len(task_labels)), list(task_labels), fontsize=8)
    ax.set_ylim(-0.04, 1.04)
    ax.set_ylabel("success rate (95% Wilson)")
    ax.set_xlabel("task")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return to_png(fig)


def robustness_plot(
    series: dict[str, Sequence[RatePoint]], differences: Sequence[ForestRow], severities: Sequence[int], title: str
) -> bytes:
    """Success per arm against severity (Wilson bands), and the paired difference with its interval below."""
    fig = _figure((6.5, 5.0))
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    for arm, pts in series.items():
        color = ARM_COLORS.get(arm, "black")
        xs = [p.x for p in pts]
        top.plot(xs, [p.rate for p in pts], marker=ARM_MARKERS.get(arm, "o"), color=color, label=arm)
        top.fill_between(xs, [p.low for p in pts], [p.high for p in pts], color=color, alpha=0.18)
    top.set_ylim(-0.04, 1.04)
    top.set_ylabel("success rate")
    top.legend(fontsize=8, frameon=False)
    top.grid(alpha=0.3)
    top.set_title(title, fontsize=10)
    xs = list(severities)
    bottom.errorbar(xs, [d.difference for d in differences],
                    yerr=[[d.difference - d.low for d in differences], [d.high - d.difference for d in differences]],
                    fmt="D", color="black", ecolor=ARM_COLORS["guarded"], capsize=3)
    bottom.axhline(0.0, color="black", linewidth=0.8)
    bottom.set_ylabel("guarded - unguarded")
    bottom.set_xlabel("severity")
    bottom.set_xticks(xs)
    bottom.grid(alpha=0.3)
    return to_png(fig)


def guard_cost_plot(labels: Sequence[str], interventions: Sequence[float], extra_queries: Sequence[float]) -> bytes:
    """Mean guard interventions and extra backbone queries per guarded episode, per condition."""
    fig = _figure((max(4.5, 1.0 + 0.9 * len(labels)), 3.0))
    ax = fig.add_subplot()
    xs = range(len(labels))
    ax.bar([x - 0.2 for x in xs], interventions, width=0.4, color=ARM_COLORS["guarded"], label="interventions")
    ax.bar([x + 0.2 for x in xs], extra_queries, width=0.4, color="#2ca02c", label="extra queries")
    ax.set_xticks(list(xs), list(labels), fontsize=8, rotation=20, ha="right")
    ax.set_ylabel("mean per guarded episode")
    ax.set_ylim(0, max([1.0, *interventions, *extra_queries]) * 1.1)  # counts: never a negative axis
    ax.legend(fontsize=8, frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.grid(axis="y", alpha=0.3)
    return to_png(fig)
