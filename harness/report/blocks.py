"""The report's building blocks (headings, paragraphs, tables, images, videos, collapsed details, image grids) and
the number formats every section uses. Built once, rendered as Markdown and as HTML by `harness.report.render`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

@dataclass
class Heading:
    level: int
    text: str


@dataclass
class Para:
    text: str
    kind: str = ""  # "warning", "verdict-pass", "verdict-fail", "verdict-inconclusive", "note"


@dataclass
class Table:
    headers: list[str]
    rows: list[list[str]]
    caption: str = ""


@dataclass
class Image:
    name: str
    png: bytes
    alt: str


@dataclass
class Video:
    path: str  # relative to the report
    caption: str


@dataclass
class Details:
    """Collapsed content (HTML `<details>`; GitHub renders the same tags in Markdown)."""

    summary: str
    blocks: list[Any]


@dataclass
class Grid:
    """Images side by side."""

    images: list[Image]


@dataclass
class Report:
    title: str
    blocks: list[Any] = field(default_factory=list)

    def add(self, *blocks: Any) -> None:
        self.blocks.extend(blocks)

    @property
    def images(self) -> list[Image]:
        out: list[Image] = []

        def walk(blocks: list[Any]) -> None:
            for b in blocks:
                if isinstance(b, Image):
                    out.append(b)
                elif isinstance(b, Grid):
                    out.extend(b.images)
                elif isinstance(b, Details):
                    walk(b.blocks)

        walk(self.blocks)
        return out


def pct(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f}%"


def pp(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{100 * x:+.{digits}f} pp"


def interval(lo: float | None, hi: float | None, signed: bool = False) -> str:
    if lo is None or hi is None:
        return "-"
    f = "{:+.1f}" if signed else "{:.1f}"
    return f"[{f.format(100 * lo)}, {f.format(100 * hi)}]"


def pvalue(p: float | None) -> str:
    if p is None:
        return "-"
    return f"{p:.2g}" if p < 0.001 else f"{p:.3f}"


def rate_cell(c: dict[str, Any] | None) -> str:
    if not c or not c["episodes"]:
        return "-"
    lo, hi = c["wilson"]
    return f"{c['successes']}/{c['episodes']} = {pct(c['success_rate'])} {interval(lo, hi)}"
