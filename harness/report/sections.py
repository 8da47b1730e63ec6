"""The report's sections for one run, each a function from the run's summary and manifest to blocks.

Every number is read from the summary (`harness.results.summary.summarize` of the final records); nothing is recomputed
here except Holm's adjustment, whose family is the whole report (it can span several runs).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from harness.report import plots
from harness.report.blocks import (
    Details,
    Grid,
    Heading,
    Image,
    Para,
    Report,
    Table,
    Video,
    interval,
    pct,
    pp,
    pvalue,
    rate_cell,
)
from harness.report.data import RunData
from harness.infra.video import video_path

ARMS = ("unguarded", "guarded")


UNREACHED = "does not reach this backbone"


def condition_label(stress_id: str, entry: dict[str, Any] | None = None) -> str:
    """The condition's name as a reader sees it, marked when its stress cannot reach the backbone (clean episodes
    under a stress label)."""
    if stress_id == "none":
        return "clean (no stress)"
    if entry is not None and (entry.get("reach") or {}).get("status") == "does not reach":
        return f"{stress_id} ({UNREACHED})"
    return stress_id


def forest_row(label: str, entry: dict[str, Any], p_adj: float | None) -> plots.ForestRow:
    """The shown interval (BCa bootstrap where valid, else the score interval) and, for a bootstrap, its percentile."""
    p = entry["paired"]
    shown = p.get("interval") or {"interval": p["bootstrap"]["interval"], "method": "bootstrap"}
    lo, hi = shown["interval"]
    plo, phi = p["bootstrap"]["percentile"] if shown["method"] == "BCa bootstrap" else (lo, hi)
    note = f"p_Holm {pvalue(p_adj)}" if p_adj is not None else ""
    if shown["method"] != "BCa bootstrap":
        note = f"{note}, score interval".lstrip(", ")
    return plots.ForestRow(label, p["bootstrap"]["difference"], lo, hi, plo, phi, note)


def run_sections(report: Report, run: RunData, out_dir: Path, margin: float, p_holm: dict, family: str,
                 multi: bool) -> None:
    """Append every section of one run. `p_holm[(run_id, stress_id)]` is the report-wide adjusted p value."""
    h = 2
    if multi:
        report.add(Heading(2, f"Run {run.run_id}"))
        h = 3
    report.add(Para(overview(run)), *[Para(w, "warning") for w in warnings(run)])
    verdict(report, run, h)
    paired_sections(report, run, h, margin, p_holm, family)
    task_sections(report, run, h)
    cost_section(report, run, h)
    sweep_sections(report, run, h)
    video_section(report, run, h, out_dir)
    manifest_sections(report, run, h)


def verdict(report: Report, run: RunData, h: int) -> None:
    clean = run.summary["conditions"].get("none", {}).get("paired")
    if not clean or not clean.get("non_inferiority"):
        return
    ni = clean["non_inferiority"]
    style = {"shown": "verdict-pass", "regression": "verdict-fail", "inconclusive": "verdict-inconclusive"}
    report.add(Heading(h, "Non-regression on the clean condition"),
               Para(f"{verdict_word(ni)}. {plain_verdict(ni)}", style[ni["verdict"]]),
               Para(f"guarded - unguarded = {pp(ni['difference'])} over {ni['pairs']} pairs "
                    f"({ni['guarded_only']} guarded-only, {ni['unguarded_only']} unguarded-only), "
                    f"{int(round(100 * ni['confidence']))}% {ni['interval_method']} interval "
                    f"{interval(ni['lower'], ni['upper'], True)} pp; exact McNemar one-sided p (guarded worse) "
                    f"{pvalue(ni['p_guarded_worse'])}. Non-inferiority is shown when the lower bound is above "
                    f"-{100 * ni['margin']:.1f} pp; `rcrm-harness check --non-regression` exits 0 (shown), "
                    f"1 (regression) or 3 (inconclusive)."))


def verdict_word(ni: dict[str, Any]) -> str:
    return {"shown": "Non-inferiority shown", "regression": "Regression",
            "inconclusive": "Inconclusive"}[ni["verdict"]]


def plain_verdict(ni: dict[str, Any]) -> str:
    """One sentence for a reader who is not a statistician."""
    margin = f"{100 * ni['margin']:.1f} points"
    worst = f"{max(0.0, -100 * ni['lower']):.1f} points"
    if ni["verdict"] == "shown":
        return (f"With 95% confidence the guard costs at most {worst} of clean success, less than the {margin} "
                f"allowed.")
    if ni["verdict"] == "regression":
        return (f"The guard makes clean episodes worse: it lost {ni['unguarded_only']} pair(s) the unguarded arm won "
                f"and won {ni['guarded_only']}, a drop the allowed {margin} does not cover or chance does not explain.")
    need = ni.get("pairs_needed")
    plan = (f" About {need} pairs with this discordance would settle it." if need
            else " No run of this discordance would show it.")
    return (f"These {ni['pairs']} pairs cannot tell whether the guard costs more than {margin}: they are consistent "
            f"with a drop of up to {worst}.{plan}")


def paired_sections(report: Report, run: RunData, h: int, margin: float, p_holm: dict, family: str) -> None:
    """The paired-difference table and forest plot, and the discordant-pair tables."""
    conds = run.summary["conditions"]
    paired = [(sid, e) for sid, e in conds.items() if "paired" in e]
    if not paired:
        return
    report.add(Heading(h, "Paired difference (guarded - unguarded)"))
    rows, forest, resamples, notes = [], [], "-", []
    for sid, e in paired:
        p = e["paired"]
        if p.get("error"):
            rows.append([condition_label(sid, e), _sev(e), str(p["pairs"])] + ["-"] * 8 + ["error: " + p["error"]])
            continue
        b, mc = p["bootstrap"], p["mcnemar"]
        shown = p.get("interval") or {"interval": b["interval"], "method": b["interval_method"], "reason": None}
        resamples = f"{b['n_resamples']:,}"
        adj = p_holm.get((run.run_id, sid))
        if shown.get("reason"):
            notes.append(f"{condition_label(sid, e)}: {shown['method']} interval, because {shown['reason']}.")
        rows.append([
            condition_label(sid, e), _sev(e), str(p["pairs"]),
            pct(e["arms"]["unguarded"]["success_rate"]), pct(e["arms"]["guarded"]["success_rate"]),
            pp(b["difference"]), interval(*shown["interval"], signed=True), shown["method"],
            interval(*b["percentile"], signed=True) if b["method"] == "bootstrap" else "-",
            pvalue(mc["p_two_sided"]), pvalue(mc["p_guarded_better"]), pvalue(adj),
        ])
        forest.append(forest_row(condition_label(sid, e), e, adj))
    report.add(Table(["condition", "severity", "pairs", "unguarded", "guarded", "difference", "95% interval (pp)",
                      "interval", "95% bootstrap percentile (pp)", "McNemar p", "p (guarded better)", "Holm p"], rows,
                     f"Intervals: BCa bootstrap ({resamples} resamples of init states within each task, both arms with "
                     f"one index) where at least 10 pairs differ, else Tango's score interval, valid at any "
                     f"discordance. McNemar: exact binomial on discordant pairs. {family}. The non-inferiority "
                     f"verdict is for the clean condition only (above)."))
    for note in notes:
        report.add(Para(note))
    if forest:
        report.add(Image(f"forest-{slug(run.run_id)}", plots.forest_plot(forest, margin),
                         "forest plot of the paired differences"))
    report.add(Heading(h, "Discordant pairs"))
    headers = ["condition", "tasks", "pairs", "both succeed", "guarded only", "unguarded only", "neither"]
    rows, task_rows = [], []
    for sid, e in paired:
        p = e["paired"]
        rows.append([condition_label(sid, e), "all"] + _table_counts(p))
        task_rows += [[condition_label(sid, e), f"task {t}"] + _table_counts(d) for t, d in (p.get("per_task") or {}).items()]
    report.add(Table(headers, rows, "Only the discordant pairs (guarded only, unguarded only) carry information "
                                    "about the difference; McNemar tests whether they split evenly."))
    if task_rows:
        report.add(Details("Discordant pairs per task", [Table(headers, task_rows)]))


def task_sections(report: Report, run: RunData, h: int) -> None:
    """Success per arm per task: one plot per condition side by side, the tables collapsed below."""
    report.add(Heading(h, "Success per arm per task"))
    task_plots, task_tables = [], []
    for sid, e in run.summary["conditions"].items():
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
        task_plots.append(Image(f"tasks-{slug(run.run_id)}-{slug(sid)}",
                                plots.task_success_plot(series, tasks, condition_label(sid, e)),
                                f"success per task, {condition_label(sid, e)}"))
    report.add(Grid(task_plots), Details("Success per task: tables (k/n, rate, 95% Wilson interval)", task_tables))


def cost_section(report: Report, run: RunData, h: int) -> None:
    """Guard interventions, extra queries and added latency (from guard_report), and measured per-episode cost."""
    rows, labels, iv_means, eq_means = [], [], [], []
    for sid, e in run.summary["conditions"].items():
        g = e["arms"].get("guarded")
        if not g:
            continue
        c = g.get("guard_cost") or {}
        pc = e.get("paired", {}).get("cost", {})
        iv, eq, lat = (c.get(k, {}) for k in ("interventions", "extra_queries", "added_latency_s"))
        rows.append([
            condition_label(sid), ", ".join(g["guards"]) or "-", str(g["episodes"]),
            _num(iv.get("total")), _num(iv.get("mean"), 2), str(iv.get("episodes_nonzero", "-")),
            _num(eq.get("total")), _num(eq.get("mean"), 2), _num(lat.get("mean"), 3),
            _num(pc.get("backbone_queries_per_episode"), 1, signed=True),
            _num(g.get("channel_redraws_mean"), 1),
            _num(pc.get("wall_s_per_episode"), 2, signed=True),
        ])
        if c:
            labels.append(condition_label(sid))
            iv_means.append(iv.get("mean") or 0.0)
            eq_means.append(eq.get("mean") or 0.0)
    if not rows:
        return
    report.add(Heading(h, "Guard interventions and cost"),
               Table(["condition", "guard", "episodes", "interventions", "per episode", "episodes with any",
                      "extra queries", "per episode", "added latency s/episode",
                      "backbone calls/episode vs unguarded", "channel re-draws/episode",
                      "wall s/episode vs unguarded"], rows,
                     "From the guarded records' guard_report (interventions, extra_queries, added_latency_s), and "
                     "the measured difference in backbone calls (compute a deployment pays) and wall time per "
                     "episode; channel re-draws are re-queries of a deterministic backbone answered with the "
                     "loop's chunk (only the stressed channels drew again; no backbone compute)."))
    if labels:
        report.add(Image(f"guard-cost-{slug(run.run_id)}", plots.guard_cost_plot(labels, iv_means, eq_means),
                         "guard interventions and extra queries per episode"))


def sweep_sections(report: Report, run: RunData, h: int) -> None:
    """A robustness curve (success against severity per arm, and the paired difference) per swept stressor."""
    sweeps = run.summary.get("sweeps") or {}
    if not sweeps:
        return
    conds = run.summary["conditions"]
    report.add(Heading(h, "Robustness curves"))
    for label, points in sweeps.items():
        entries = [(p["severity"], p["stress_id"], conds[p["stress_id"]]) for p in points]
        series = {}
        for a in ARMS:
            pts = [plots.RatePoint(sev, c["success_rate"], *c["wilson"])
                   for sev, _, e in entries if (c := e["arms"].get(a)) and c["episodes"]]
            if pts:
                series[a] = pts
        diffs = [forest_row(str(sev), e, None) for sev, _, e in entries if e.get("paired", {}).get("bootstrap")]
        rows = [[str(sev), sid] + [rate_cell(e["arms"].get(a)) for a in ARMS] + [_diff_cell(e)]
                for sev, sid, e in entries]
        report.add(Heading(h + 1, label),
                   Table(["severity", "condition", "unguarded", "guarded", "difference [95% CI]"], rows))
        if diffs and len(diffs) == len(entries):
            report.add(Image(f"robustness-{slug(run.run_id)}-{slug(label)}",
                             plots.robustness_plot(series, diffs, [sev for sev, _, _ in entries],
                                                   f"{label}: success against severity"),
                             f"robustness curve, {label}"))


def video_section(report: Report, run: RunData, h: int, out_dir: Path) -> None:
    videos = []
    for r in run.records:
        path = video_path(run.directory, r.stress_id, r.task_id, r.init_index, r.arm)
        if path.exists():
            outcome = "error" if r.error else ("success" if r.success else "failure")
            videos.append(Video(os.path.relpath(path, out_dir),
                                f"{condition_label(r.stress_id)}, task {r.task_id}, init {r.init_index}, {r.arm}: "
                                f"{outcome} after {r.steps} steps"))
    if videos:
        report.add(Heading(h, "Videos"), *videos)


def manifest_sections(report: Report, run: RunData, h: int) -> None:
    m, proto = run.manifest, run.protocol
    bb = m.get("backbone", {})
    guard = m.get("guard")
    git = m.get("git", {})
    spec = (bb.get("loaded") or {}).get("spec") or {}
    rows = [
        ["command", " ".join(m.get("command", []))],
        ["run id", run.run_id],
        ["harness", f"{m.get('harness_version')} (git {str(git.get('commit'))[:12]}{', dirty' if git.get('dirty') else ''})"],
        ["backbone", f"{bb.get('name')} {bb.get('version')} from {_origin(bb.get('origin'))}; options {bb.get('options') or {}}"],
        ["backbone privileged", str(bool(spec.get("privileged")))],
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
    constants = m.get("protocol_constants") or {}
    versions = m.get("versions") or {}
    report.add(Heading(h, "Manifest"), Table(["", ""], rows),
               Heading(h + 1, "Protocol constants"),
               Table(["protocol constant", "value"], [[k, _short(v)] for k, v in sorted(constants.items())]
                     + [["max_steps (this run)", str(proto.get("max_steps"))],
                        ["official max_steps", str(proto.get("official_max_steps", True))]]),
               Heading(h + 1, "Versions"),
               Table(["package", "version"], [[k, str(v)] for k, v in versions.items() if v is not None]))
    if m.get("stress"):
        report.add(Heading(h + 1, "Stress conditions"),
                   Table(["stress condition", "stressors (name, version, severity, parameters)"],
                         [[sid, json.dumps(desc, sort_keys=True)] for sid, desc in m["stress"].items()]))


def overview(run: RunData) -> str:
    m, proto, recs = run.manifest, run.protocol, run.records
    guard = m.get("guard")
    arms = sorted({r.arm for r in recs}, key=ARMS.index)
    return (f"Suite {proto.get('suite')}, backbone {proto.get('backbone')} {proto.get('backbone_version')}, "
            f"guard {guard['name'] + ' ' + str(guard.get('version')) if guard else 'none'}; "
            f"{len(recs)} episodes ({', '.join(arms)}), {len(run.summary['conditions'])} stress condition(s), "
            f"max_steps {proto.get('max_steps')}, seed {proto.get('seed')}.")


def warnings(run: RunData) -> list[str]:
    out = []
    proto = run.protocol
    if proto.get("official_max_steps") is False:
        out.append(f"max_steps {proto.get('max_steps')} overrides the suite's official budget: these numbers are not "
                   "comparable with published LIBERO results.")
    unfinished = run.unfinished_note(run.run_id)
    if unfinished:
        out.append(f"Unfinished: {unfinished}.")
    errors = [r for r in run.records if r.error]
    if errors:
        kinds = sorted({r.error["type"] for r in errors if r.error})
        out.append(f"{len(errors)} episode(s) ended with an error ({', '.join(kinds)}); they count as failures.")
    for sid, e in run.summary["conditions"].items():
        if e.get("paired", {}).get("error"):
            out.append(f"{sid}: {e['paired']['error']}")
    unreached = [sid for sid, e in run.summary["conditions"].items()
                 if (e.get("reach") or {}).get("status") == "does not reach"]
    if unreached:
        out.append(f"{', '.join(unreached)}: the stress {UNREACHED} (it changes an input the backbone does not read), "
                   "so these are clean episodes under a stress label.")
    if any(r.privileged for r in run.records):
        out.append("Some episodes are privileged: the backbone or guard read simulator state a real robot lacks.")
    return out


def slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in text).strip("-") or "x"


def _table_counts(d: dict[str, Any]) -> list[str]:
    return [str(d[k]) for k in ("pairs", "both_succeed", "guarded_only", "unguarded_only", "neither")]


def _diff_cell(entry: dict[str, Any]) -> str:
    p = entry.get("paired", {})
    b = p.get("bootstrap")
    if not b:
        return "-"
    shown = p.get("interval") or {"interval": b["interval"]}
    return f"{pp(b['difference'])} {interval(*shown['interval'], signed=True)}"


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
