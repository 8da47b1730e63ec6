"""The run report: `report.md` and a self-contained `report.html` (plots embedded as base64 PNG).

The report is built once as a list of neutral blocks (headings, paragraphs, tables, images, videos) and rendered
twice, so the Markdown and the HTML always say the same thing. Every number comes from `harness.summary`
recomputed from the final records (the same function and generator keys as `summary.json`, so they agree).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness import plots
from harness.records import EpisodeRecord, RecordError, read_records, write_text_atomic
from harness.runner import final_records
from harness.stats import DEFAULT_MARGIN, holm
from harness.summary import summarize
from harness.video import video_path

ARMS = ("unguarded", "guarded")


# ---------------------------------------------------------------------------------------------------------------
# Loading


@dataclass
class RunData:
    directory: Path
    manifest: dict[str, Any]
    records: list[EpisodeRecord]
    summary: dict[str, Any]

    @property
    def run_id(self) -> str:
        return str(self.manifest.get("run_id") or self.directory.name)

    @property
    def protocol(self) -> dict[str, Any]:
        return self.manifest.get("protocol", {})


class RunDirError(ValueError):
    """A directory that is not a readable run (no manifest, malformed records)."""


def load_run(directory: str | os.PathLike[str], *, margin: float = DEFAULT_MARGIN, n_resamples: int | None = None) -> RunData:
    d = Path(directory)
    manifest_path = d / "manifest.json"
    if not manifest_path.exists():
        raise RunDirError(f"{d} is not a run directory (no manifest.json)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{manifest_path} is not valid JSON ({exc.msg})") from None
    try:
        records = final_records(read_records(d / "records.jsonl"))
    except RecordError as exc:
        raise RunDirError(str(exc)) from None
    if not records:
        raise RunDirError(f"{d} has no records yet")
    kwargs: dict[str, Any] = {"margin": margin}
    if n_resamples is not None:
        kwargs["n_resamples"] = n_resamples
    return RunData(d, manifest, records, summarize(records, **kwargs))


# ---------------------------------------------------------------------------------------------------------------
# Blocks


@dataclass
class Heading:
    level: int
    text: str


@dataclass
class Para:
    text: str
    kind: str = ""  # "warning", "verdict-pass", "verdict-fail", "note"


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


# ---------------------------------------------------------------------------------------------------------------
# Building


def condition_label(stress_id: str, entry: dict[str, Any]) -> str:
    return "clean (no stress)" if stress_id == "none" else stress_id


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
        rows = [_forest_row(f"{run.run_id} | {condition_label(sid, e)}", e, p_holm[(run.run_id, sid)])
                for run, sid, e in comparisons]
        if rows:
            report.add(Heading(2, "Paired difference across runs"),
                       Image("forest-all", plots.forest_plot(rows, margin), "forest plot of every comparison"))
    for run in runs:
        _run_sections(report, run, out_dir, margin, p_holm, family, multi=multi)
    return report


def _forest_row(label: str, entry: dict[str, Any], p_adj: float | None) -> plots.ForestRow:
    b = entry["paired"]["bootstrap"]
    lo, hi = b["interval"]
    note = f"p_Holm {pvalue(p_adj)}" if p_adj is not None else ""
    return plots.ForestRow(label, b["difference"], lo, hi, b["percentile"][0], b["percentile"][1], note)


def _run_sections(report: Report, run: RunData, out_dir: Path, margin: float, p_holm: dict, family: str,
                  multi: bool) -> None:
    s = run.summary
    m = run.manifest
    proto = run.protocol
    conds = s["conditions"]
    h = 2
    if multi:
        report.add(Heading(2, f"Run {run.run_id}"))
        h = 3
    report.add(Para(_overview(run)))
    for w in _warnings(run):
        report.add(Para(w, "warning"))

    paired = [(sid, e) for sid, e in conds.items() if "paired" in e]
    # -- verdict on the clean condition ---------------------------------------------------------------------------
    clean = conds.get("none", {}).get("paired")
    if clean and clean.get("non_inferiority"):
        ni = clean["non_inferiority"]
        word = "PASS" if ni["passes"] else "FAIL"
        report.add(Heading(h, "Non-regression on the clean condition"),
                   Para(f"{word}: guarded - unguarded = {pp(ni['difference'])}, {int(100 * ni['confidence'])}% "
                        f"{ni['interval_method']} interval {interval(ni['lower'], ni['upper'], True)} pp; passes when "
                        f"the lower bound is above -{100 * ni['margin']:.1f} pp (margin {ni['margin']:g}).",
                        "verdict-pass" if ni["passes"] else "verdict-fail"))

    # -- paired differences ---------------------------------------------------------------------------------------
    if paired:
        report.add(Heading(h, "Paired difference (guarded - unguarded)"))
        rows, forest = [], []
        for sid, e in paired:
            p = e["paired"]
            if p.get("error"):
                rows.append([condition_label(sid, e), _sev(e), str(p["pairs"]), "-", "-", "-", "-", "-", "-", "-",
                             "-", "error: " + p["error"]])
                continue
            b, mc = p["bootstrap"], p["mcnemar"]
            adj = p_holm.get((run.run_id, sid))
            ni = p["non_inferiority"]
            rows.append([
                condition_label(sid, e), _sev(e), str(p["pairs"]),
                pct(e["arms"]["unguarded"]["success_rate"]), pct(e["arms"]["guarded"]["success_rate"]),
                pp(b["difference"]), interval(*(b["bca"] or [None, None]), signed=True),
                interval(*b["percentile"], signed=True), pvalue(mc["p_two_sided"]), pvalue(mc["p_guarded_better"]),
                pvalue(adj), ("pass" if ni["passes"] else "FAIL"),
            ])
            forest.append(_forest_row(condition_label(sid, e), e, adj))
        report.add(Table(["condition", "severity", "pairs", "unguarded", "guarded", "difference", "95% BCa (pp)",
                          "95% percentile (pp)", "McNemar p", "p (guarded better)", "Holm p",
                          f"non-inferior (margin {margin:g})"], rows,
                         f"Bootstrap: {p_first(paired, 'n_resamples')} resamples of init states within each task, "
                         f"both arms with one index. McNemar: exact binomial on discordant pairs. {family}."))
        if forest:
            report.add(Image(f"forest-{_slug(run.run_id)}", plots.forest_plot(forest, margin),
                             "forest plot of the paired differences"))
        # -- discordant pairs ---------------------------------------------------------------------------------------
        report.add(Heading(h, "Discordant pairs"))
        headers = ["condition", "tasks", "pairs", "both succeed", "guarded only", "unguarded only", "neither"]
        rows, task_rows = [], []
        for sid, e in paired:
            p = e["paired"]
            rows.append([condition_label(sid, e), "all", str(p["pairs"]), str(p["both_succeed"]), str(p["guarded_only"]),
                         str(p["unguarded_only"]), str(p["neither"])])
            for t, d in (p.get("per_task") or {}).items():
                task_rows.append([condition_label(sid, e), f"task {t}", str(d["pairs"]), str(d["both_succeed"]),
                                  str(d["guarded_only"]), str(d["unguarded_only"]), str(d["neither"])])
        report.add(Table(headers, rows, "Only the discordant pairs (guarded only, unguarded only) carry information "
                                        "about the difference; McNemar tests whether they split evenly."))
        if task_rows:
            report.add(Details("Discordant pairs per task", [Table(headers, task_rows)]))

    # -- success per arm per task ----------------------------------------------------------------------------------
    report.add(Heading(h, "Success per arm per task"))
    task_plots, task_tables = [], []
    for sid, e in conds.items():
        arms = [a for a in ARMS if a in e["arms"]]
        tasks = sorted({t for a in arms for t in e["arms"][a]["per_task"]}, key=int)
        rows = []
        for t in tasks:
            name = next(e["arms"][a]["per_task"][t]["task_name"] for a in arms if t in e["arms"][a]["per_task"])
            rows.append([t, name] + [rate_cell(e["arms"][a]["per_task"].get(t)) for a in arms])
        rows.append(["all", ""] + [rate_cell(e["arms"][a]) for a in arms])
        task_tables += [Heading(h + 1, condition_label(sid, e)),
                        Table(["task", "name"] + [f"{a} (95% Wilson)" for a in arms], rows)]
        series = {a: [plots.RatePoint(i, c["success_rate"], *c["wilson"])
                      for i, t in enumerate(tasks) if (c := e["arms"][a]["per_task"].get(t)) and c["episodes"]]
                  for a in arms}
        task_plots.append(Image(f"tasks-{_slug(run.run_id)}-{_slug(sid)}",
                                plots.task_success_plot(series, tasks, condition_label(sid, e)),
                                f"success per task, {condition_label(sid, e)}"))
    report.add(Grid(task_plots), Details("Success per task: tables (k/n, rate, 95% Wilson interval)", task_tables))

    # -- guard interventions and cost ------------------------------------------------------------------------------
    cost_rows, labels, iv_means, eq_means = [], [], [], []
    for sid, e in conds.items():
        g = e["arms"].get("guarded")
        if not g:
            continue
        c = g.get("guard_cost")
        pc = e.get("paired", {}).get("cost", {})
        iv = (c or {}).get("interventions", {})
        eq = (c or {}).get("extra_queries", {})
        lat = (c or {}).get("added_latency_s", {})
        cost_rows.append([
            condition_label(sid, e), ", ".join(g["guards"]) or "-", str(g["episodes"]),
            _num(iv.get("total")), _num(iv.get("mean"), 2), str(iv.get("episodes_nonzero", "-")),
            _num(eq.get("total")), _num(eq.get("mean"), 2), _num(lat.get("mean"), 3),
            _num(pc.get("backbone_queries_per_episode"), 1, signed=True), _num(pc.get("wall_s_per_episode"), 2, signed=True),
        ])
        if c:
            labels.append(condition_label(sid, e))
            iv_means.append(iv.get("mean") or 0.0)
            eq_means.append(eq.get("mean") or 0.0)
    if cost_rows:
        report.add(Heading(h, "Guard interventions and cost"),
                   Table(["condition", "guard", "episodes", "interventions", "per episode", "episodes with any",
                          "extra queries", "per episode", "added latency s/episode",
                          "backbone queries/episode vs unguarded", "wall s/episode vs unguarded"], cost_rows,
                         "From the guarded records' guard_report (interventions, extra_queries, added_latency_s), "
                         "and the measured difference in backbone queries and wall time per episode."))
        if labels:
            report.add(Image(f"guard-cost-{_slug(run.run_id)}", plots.guard_cost_plot(labels, iv_means, eq_means),
                             "guard interventions and extra queries per episode"))

    # -- robustness curves -----------------------------------------------------------------------------------------
    if s.get("sweeps"):
        report.add(Heading(h, "Robustness curves"))
        for label, points in s["sweeps"].items():
            sevs = [p["severity"] for p in points]
            series = {}
            for a in ARMS:
                pts = [plots.RatePoint(p["severity"], c["success_rate"], *c["wilson"])
                       for p in points if (c := conds[p["stress_id"]]["arms"].get(a)) and c["episodes"]]
                if pts:
                    series[a] = pts
            diffs = [_forest_row(str(p["severity"]), conds[p["stress_id"]], None) for p in points
                     if conds[p["stress_id"]].get("paired", {}).get("bootstrap")]
            rows = [[str(p["severity"]), p["stress_id"]] +
                    [rate_cell(conds[p["stress_id"]]["arms"].get(a)) for a in ARMS] +
                    [_diff_cell(conds[p["stress_id"]])] for p in points]
            report.add(Heading(h + 1, label),
                       Table(["severity", "condition", "unguarded", "guarded", "difference [95% CI]"], rows))
            if diffs and len(diffs) == len(sevs):
                report.add(Image(f"robustness-{_slug(run.run_id)}-{_slug(label)}",
                                 plots.robustness_plot(series, diffs, sevs, f"{label}: success against severity"),
                                 f"robustness curve, {label}"))

    # -- videos ----------------------------------------------------------------------------------------------------
    videos = []
    for r in run.records:
        path = video_path(run.directory, r.stress_id, r.task_id, r.init_index, r.arm)
        if path.exists():
            rel = os.path.relpath(path, out_dir)
            outcome = "error" if r.error else ("success" if r.success else "failure")
            videos.append(Video(rel, f"{condition_label(r.stress_id, {})}, task {r.task_id}, init {r.init_index}, "
                                     f"{r.arm}: {outcome} after {r.steps} steps"))
    if videos:
        report.add(Heading(h, "Videos"), *videos)

    # -- manifest --------------------------------------------------------------------------------------------------
    report.add(Heading(h, "Manifest"))
    bb = m.get("backbone", {})
    guard = m.get("guard")
    git = m.get("git", {})
    rows = [
        ["command", " ".join(m.get("command", []))],
        ["run id", run.run_id],
        ["harness", f"{m.get('harness_version')} (git {str(git.get('commit'))[:12]}{', dirty' if git.get('dirty') else ''})"],
        ["backbone", f"{bb.get('name')} {bb.get('version')} from {_origin(bb.get('origin'))}; options {bb.get('options') or {}}"],
        ["backbone privileged", str(bool(((bb.get('loaded') or {}).get('spec') or {}).get('privileged')))],
        ["guard", "none (unguarded only)" if not guard else
         f"{guard.get('name')} {guard.get('version')} from {_origin(guard.get('origin'))}; options {guard.get('options') or {}}"],
        ["guard privileged", "-" if not guard else str(bool(guard.get("privileged")))],
        ["records say privileged", str(any(r.privileged for r in run.records))],
        ["seed", str(proto.get("seed"))],
        ["tasks / init states", f"{len(proto.get('tasks', []))} tasks {_span(proto.get('tasks'))}, "
                                f"{len(proto.get('inits', []))} init states {_span(proto.get('inits'))}"],
        ["calibration", str(proto.get("calibration"))],
        ["host", ", ".join(f"{k} {v}" for k, v in (m.get("host") or {}).items() if v is not None)],
    ]
    report.add(Table(["", ""], rows))
    constants = m.get("protocol_constants") or {}
    report.add(Heading(h + 1, "Protocol constants"),
               Table(["protocol constant", "value"], [[k, _short(v)] for k, v in sorted(constants.items())]
                     + [["max_steps (this run)", str(proto.get("max_steps"))],
                        ["official max_steps", str(proto.get("official_max_steps", True))]]))
    versions = m.get("versions") or {}
    report.add(Heading(h + 1, "Versions"),
               Table(["package", "version"], [[k, str(v)] for k, v in versions.items() if v is not None]))
    if m.get("stress"):
        rows = [[sid, _short(desc)] for sid, desc in m["stress"].items()]
        report.add(Heading(h + 1, "Stress conditions"),
                   Table(["stress condition", "stressors (name, version, severity, parameters)"], rows))


def p_first(paired: list, key: str) -> str:
    for _, e in paired:
        b = e["paired"].get("bootstrap")
        if b:
            return f"{b[key]:,}"
    return "-"


def _overview(run: RunData) -> str:
    m, proto, recs = run.manifest, run.protocol, run.records
    guard = m.get("guard")
    arms = sorted({r.arm for r in recs}, key=ARMS.index)
    return (f"Suite {proto.get('suite')}, backbone {proto.get('backbone')} {proto.get('backbone_version')}, "
            f"guard {guard['name'] + ' ' + str(guard.get('version')) if guard else 'none'}; "
            f"{len(recs)} episodes ({', '.join(arms)}), {len(run.summary['conditions'])} stress condition(s), "
            f"max_steps {proto.get('max_steps')}, seed {proto.get('seed')}.")


def _warnings(run: RunData) -> list[str]:
    out = []
    proto = run.protocol
    if proto.get("official_max_steps") is False:
        out.append(f"max_steps {proto.get('max_steps')} overrides the suite's official budget: these numbers are not "
                   "comparable with published LIBERO results.")
    errors = sum(r.error is not None for r in run.records)
    if errors:
        kinds = sorted({r.error["type"] for r in run.records if r.error})
        out.append(f"{errors} episode(s) ended with an error ({', '.join(kinds)}); they count as failures.")
    for sid, e in run.summary["conditions"].items():
        if e.get("paired", {}).get("error"):
            out.append(f"{sid}: {e['paired']['error']}")
    if any(r.privileged for r in run.records):
        out.append("Some episodes are privileged: the backbone or guard read simulator state a real robot lacks.")
    return out


def _diff_cell(entry: dict[str, Any]) -> str:
    b = entry.get("paired", {}).get("bootstrap")
    if not b:
        return "-"
    return f"{pp(b['difference'])} {interval(*b['interval'], signed=True)}"


def _sev(entry: dict[str, Any]) -> str:
    sev = entry.get("stress", {}).get("severity")
    return "-" if sev is None else str(sev)


def _num(x: Any, digits: int = 0, signed: bool = False) -> str:
    if x is None:
        return "-"
    return f"{x:+.{digits}f}" if signed else f"{x:.{digits}f}"


def _origin(origin: Any) -> str:
    if not isinstance(origin, dict):
        return str(origin)
    return f"{origin.get('distribution') or origin.get('module')} {origin.get('version') or ''}".strip()


def _span(xs: list[int] | None) -> str:
    if not xs:
        return ""
    return f"({xs[0]}..{xs[-1]})" if xs == list(range(xs[0], xs[-1] + 1)) else f"({', '.join(map(str, xs))})"


def _short(value: Any, limit: int = 160) -> str:
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in text).strip("-") or "x"


# ---------------------------------------------------------------------------------------------------------------
# Writing


def write_report(runs: list[RunData], out_dir: Path, margin: float = DEFAULT_MARGIN) -> tuple[Path, Path]:
    """Write report.md (plots as PNG files in report_plots/) and the self-contained report.html."""
    from harness.report_render import render_html, render_markdown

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
