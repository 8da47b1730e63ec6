"""Reading a generated report.html back in tests: its headings, tables, images and links."""

from __future__ import annotations

import base64
from html.parser import HTMLParser
from pathlib import Path


class _Html(HTMLParser):
    """Collects headings, embedded plots, video sources and table cells of a report."""

    def __init__(self) -> None:
        super().__init__()
        self.headings: list[str] = []
        self.plots: dict[str, bytes] = {}
        self.videos: list[str] = []
        self.cells: list[str] = []
        self._in: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag in ("h1", "h2", "h3", "td"):
            self._in = tag
            if tag != "td":
                self.headings.append("")
            else:
                self.cells.append("")
        if tag == "img" and a.get("src", "").startswith("data:image/png;base64,"):
            self.plots[a["data-plot"]] = base64.b64decode(a["src"].split(",", 1)[1])
        if tag == "video":
            self.videos.append(a["src"])

    def handle_endtag(self, tag):
        if tag == self._in:
            self._in = None

    def handle_data(self, data):
        if self._in in ("h1", "h2", "h3"):
            self.headings[-1] += data
        elif self._in == "td":
            self.cells[-1] += data


def parse_report(path: Path) -> _Html:
    p = _Html()
    p.feed(path.read_text())
    return p
