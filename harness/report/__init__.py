"""The run report: `report.md` and a self-contained `report.html` (plots embedded as base64 PNG).

The report is built once as a list of neutral blocks (`harness.report.blocks`) by the section functions of
`harness.report.sections`, and rendered twice (`harness.report.render`), so the Markdown and the HTML always say
the same thing. Every number comes from `harness.results.summary.summarize` of the final records: the same function and
generator keys as `summary.json`, so the report and the summary agree.
"""

from __future__ import annotations

from pathlib import Path

from harness.report import plots
from harness.results.records import write_text_atomic
from harness.report.blocks import Heading, Image, Para, Report
# The run's data, loaded once for every command that reads runs (check, compare, audit, report).
from harness.report.data import RunData, RunDirError, load_run
from harness.report.sections import condition_label, forest_row, run_sections
from harness.results.stats import DEFAULT_MARGIN, holm


__all__ = ["RunData", "RunDirError", "build_report", "load_run", "write_report"]


def build_report(runs: list[RunData], out_dir: Path, margin: float = DEFAULT_MARGIN) -> Report:
    """All sections for one or several runs; video links are relative to `out_dir`."""
    multi = len(runs) > 1
    title = f"rcrm-harness report: {runs[0].run_id}" if not multi else f"rcrm-harness report: {len(runs)} runs"
    report = Report(title)
    comparisons = [(run, sid, e) for run in runs for sid, e in run.summary["conditions"].items()
                   if e.get("paired", {}).get("mcnemar")]
    adjusted = holm([e["paired"]["mcnemar"]["p_two_sided"] for _, _, e in comparisons])
    p_holm = {(run.run_id, sid): p for (run, sid, _), p in zip(comparisons, adjusted)}
    family = f"Holm over the {len(comparisons)} paired comparison(s) in this report"
    if multi:
        report.add(Para(f"Runs: {', '.join(r.run_id for r in runs)}. {family}."))
        rows = [forest_row(f"{run.run_id} | {condition_label(sid)}", e, p_holm[(run.run_id, sid)])
                for run, sid, e in comparisons]
        if rows:
            report.add(Heading(2, "Paired difference across runs"),
                       Image("forest-all", plots.forest_plot(rows, margin), "forest plot of every comparison"))
    for run in runs:
        run_sections(report, run, out_dir, margin, p_holm, family, multi=multi)
    return report


def write_report(runs: list[RunData], out_dir: Path, margin: float = DEFAULT_MARGIN) -> tuple[Path, Path]:
    """Write report.md (plots as PNG files in report_plots/) and the self-contained report.html."""
    from harness.report.render import render_html, render_markdown

    out_dir.mkdir(parents=True, exist_ok=True)
    report = build_report(runs, out_dir, margin)
    plot_dir = out_dir / "report_plots"
    plot_dir.mkdir(exist_ok=True)
    for img in report.images:
        (plot_dir / f"{img.name}.png").write_bytes(img.png)
    md_path, html_path = out_dir / "report.md", out_dir / "report.html"
    write_text_atomic(md_path, render_markdown(report, "report_plots"))
    write_text_atomic(html_path, render_html(report))
    for path in (md_path, html_path):
        path.chmod(0o644)  # the atomic writer's temporary file is private; a report is meant to be read
    return md_path, html_path
