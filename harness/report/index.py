"""`rcrm-harness report --index DIR`: one self-contained HTML page listing every run under DIR.

A run is any folder below DIR (DIR itself included) holding a manifest.json: a run directory as `run` writes it, or a
published one (records.jsonl.gz, or only summary.json). One row per stress condition of each run: suite, backbone
(marked privileged where it or the guard reads simulator state), stress, guard, pairs, each arm's success with its
Wilson interval, the paired difference with the interval a report shows, the clean verdict of
`rcrm-harness check --non-regression` on the clean condition, and a link to the run's report.html when one exists.
A folder that cannot be read gets a row with the reason; it does not stop the page.
"""

from __future__ import annotations

import html
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.report.blocks import interval, pp, rate_cell
from harness.report.data import RunData, RunDirError, load_run_or_summary
from harness.results.stats import DEFAULT_MARGIN

CLEAN = "none"
INDEX_NAME = "index.html"
VERDICT_CLASS = {"shown": "pass", "regression": "fail", "inconclusive": "inconclusive"}

INDEX_CSS = """
body { max-width: 1640px; }
td.pass { background: #e8f5e9 !important; font-weight: 600; }
td.fail { background: #fdecea !important; font-weight: 600; }
td.inconclusive { background: #fff8e1 !important; font-weight: 600; }
td.error { color: #b00020; }
span.privileged { color: #b35900; font-weight: 600; }
td.num { text-align: right; white-space: nowrap; }
td.run, td.rate, td.stress, td.nowrap { white-space: nowrap; }
code { background: #f4f4f4; padding: 0 .2em; font-size: .92em; }
"""


@dataclass
class IndexRow:
    """One stress condition of one run, as the index shows it (every cell already text)."""

    run: str
    suite: str = ""
    backbone: str = ""
    privileged: bool = False
    condition: str = ""
    guard: str = ""
    pairs: str = "-"
    unguarded: str = "-"
    guarded: str = "-"
    difference: str = "-"
    interval_method: str = ""
    verdict: str | None = None  # shown / regression / inconclusive, on the clean condition only
    verdict_line: str = ""
    report: str | None = None  # href of report.html, relative to the index page
    run_dir: str = ""
    error: str | None = None
    notes: list[str] = field(default_factory=list)


def find_runs(root: Path) -> list[Path]:
    """Every folder at or below `root` with a manifest.json, in path order (hidden folders skipped)."""
    found = [p.parent for p in root.rglob("manifest.json")
             if not any(part.startswith(".") for part in p.parent.relative_to(root).parts)]
    return sorted(found)


def is_privileged(run: RunData) -> bool:
    """The backbone or the guard reads simulator state (the records' flags as summarised, and the manifest)."""
    arms = [a for e in run.summary.get("conditions", {}).values() for a in e.get("arms", {}).values()]
    spec = ((run.manifest.get("backbone") or {}).get("loaded") or {}).get("spec") or {}
    guard = run.manifest.get("guard") or {}
    return any(a.get("privileged") for a in arms) or bool(spec.get("privileged")) or bool(guard.get("privileged"))


def run_rows(run: RunData, name: str, href_base: Path, shown_dir: str) -> list[IndexRow]:
    """The rows of one run; `shown_dir` is the run's folder as the reader named it (for the report command)."""
    from harness.results.verdict import verdict_line

    report = run.directory / "report.html"
    href = os.path.relpath(report, href_base).replace(os.sep, "/") if report.exists() else None
    base = dict(run=name, suite=str(run.protocol.get("suite", "?")),
                backbone=str((run.manifest.get("backbone") or {}).get("name") or run.protocol.get("backbone")),
                privileged=is_privileged(run), guard=str(run.protocol.get("guard") or "off"), report=href,
                run_dir=shown_dir)
    notes = [] if run.records or not run.summary else ["summary only (records not kept)"]
    if run.records and run.unfinished_note():
        notes.append(f"unfinished: {len(run.records)} of {run.planned_episodes} episodes")
    rows = []
    for stress_id, entry in run.summary.get("conditions", {}).items():
        arms = entry.get("arms", {})
        p = entry.get("paired") or {}
        row = IndexRow(**base, condition=stress_id, notes=list(notes), unguarded=rate_cell(arms.get("unguarded")),
                       guarded=rate_cell(arms.get("guarded")))
        if p.get("error"):  # the arms are still worth showing; the difference cell says why there is none
            row.difference = f"no paired statistics: {p['error']}"
        elif p.get("interval"):
            shown = p["interval"]
            row.pairs = str(p["pairs"])
            row.difference = f"{pp(p['difference'])} {interval(*shown['interval'], signed=True)}"
            row.interval_method = shown["method"]
            ni = p.get("non_inferiority")
            if stress_id == CLEAN and ni:
                row.verdict, row.verdict_line = ni["verdict"], verdict_line(ni)
        rows.append(row)
    return rows or [IndexRow(**base, error="no stress condition in its summary")]


def index_rows(root: Path, out_dir: Path, margin: float = DEFAULT_MARGIN) -> list[IndexRow]:
    rows: list[IndexRow] = []
    for directory in find_runs(root):
        name = directory.relative_to(root).as_posix() if directory != root else directory.name
        try:
            run = load_run_or_summary(directory, margin=margin)
        except RunDirError as exc:  # one unreadable folder is one row, not a failed page
            rows.append(IndexRow(run=name, run_dir=name, error=str(exc)))
            continue
        rows.extend(run_rows(run, name, out_dir, directory.as_posix()))
    return rows


HEADERS = ["run", "suite", "backbone", "stress", "guard", "pairs", "unguarded", "guarded",
           "guarded - unguarded [95%]", "clean verdict", "report"]


def render_index(rows: list[IndexRow], root_label: str, margin: float = DEFAULT_MARGIN) -> str:
    from harness import __version__
    from harness.results.verdict import VERDICT_WORDS
    from harness.report.render import CSS

    e = html.escape
    runs = len(dict.fromkeys(r.run for r in rows))
    body = []
    for r in rows:
        if r.error:
            body.append(f'<tr><td class="run">{e(r.run)}</td><td class="error" colspan="{len(HEADERS) - 1}">'
                        f"cannot read: {e(r.error)}</td></tr>")
            continue
        backbone = e(r.backbone) + (' <span class="privileged">(privileged)</span>' if r.privileged else "")
        condition = "clean" if r.condition == CLEAN else r.condition
        if r.verdict:
            verdict = (f'<td class="{VERDICT_CLASS[r.verdict]}" title="{e(r.verdict_line)}">'
                       f"{e(VERDICT_WORDS[r.verdict])}</td>")
        else:
            verdict = '<td>-</td>'
        if r.report:
            report = f'<a href="{e(r.report)}">report</a>'
        else:
            report = f"<code>rcrm-harness report {e(r.run_dir)}</code>"
        notes = "".join(f"<br><small>{e(n)}</small>" for n in r.notes)
        method = f"<br><small>{e(r.interval_method)}</small>" if r.interval_method else ""
        diff_class = ' class="nowrap"' if r.interval_method else ""  # a number stays on one line, a reason wraps
        body.append(f'<tr><td class="run">{e(r.run)}{notes}</td><td>{e(r.suite)}</td><td>{backbone}</td>'
                    f'<td class="stress">{e(condition)}</td><td>{e(r.guard)}</td><td class="num">{e(r.pairs)}</td>'
                    f'<td class="rate">{e(r.unguarded)}</td><td class="rate">{e(r.guarded)}</td>'
                    f"<td{diff_class}>{e(r.difference)}{method}</td>"
                    f"{verdict}<td>{report}</td></tr>")
    if not rows:
        body.append(f'<tr><td colspan="{len(HEADERS)}">no run here (no folder with a manifest.json)</td></tr>')
    head = "".join(f"<th>{e(h)}</th>" for h in HEADERS)
    title = f"rcrm-harness runs: {root_label}"
    explain = (f"{runs} run(s), one row per stress condition. Success: k/n = rate [95% Wilson]. The paired difference "
               "is guarded - unguarded in points with the interval the run's report shows (BCa bootstrap, or Tango's "
               "score interval with few discordant pairs). Clean verdict: <code>rcrm-harness check "
               f"--non-regression</code> at margin {100 * margin:.1f} pp on the clean condition (hover for its line). "
               "Privileged: the backbone or guard reads simulator state a real robot lacks. Where a run has no "
               "report.html, the command in its last column writes one.")
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', f"<title>{e(title)}</title>",
        f"<style>{CSS}{INDEX_CSS}</style></head><body>", f"<h1>{e(title)}</h1>", f"<p>{explain}</p>",
        f"<table><tr>{head}</tr>", *body, "</table>",
        f"<p><small>Written by rcrm-harness {e(__version__)} (<code>rcrm-harness report --index</code>).</small></p>",
        "</body></html>",
    ]) + "\n"


def write_index(root: Path, out: Path | None = None, margin: float = DEFAULT_MARGIN) -> tuple[Path, int]:
    """Write the index page (default ROOT/index.html); returns its path and how many runs it lists."""
    from harness.results.records import write_text_atomic

    path = out if out is not None else root / INDEX_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = index_rows(root, path.parent, margin)
    write_text_atomic(path, render_index(rows, root.name or str(root), margin))
    path.chmod(0o644)
    return path, len(dict.fromkeys(r.run for r in rows))
