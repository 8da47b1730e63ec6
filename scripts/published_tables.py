"""Every table the README and docs publish, regenerated from the committed runs in results/published/.

A table lives in README.md or docs/*.md between two markers; NAME is a key of TABLES below:

    <!-- table:NAME -->
    | generated | markdown | table |
    <!-- /table -->

    .venv/bin/python scripts/published_tables.py --check    # exit 1, listing every block that differs or is unknown
    .venv/bin/python scripts/published_tables.py --write    # rewrite every block from the data
    .venv/bin/python scripts/published_tables.py --show NAME  # print one table

Numbers come from each published run's records through `harness.report.data.load_run` (the statistics of
summary.json and `rcrm-harness report`: Wilson intervals, exact McNemar, the paired interval a reader is shown); a
run published without its records is read from its summary.json. A run whose backbone or guard reads simulator state
is marked "privileged" in every table that shows it.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness.report.blocks import interval, pp, pvalue, rate_cell  # noqa: E402
from harness.report.data import RunData, RunDirError, load_run_or_summary  # noqa: E402
from harness.report.index import is_privileged  # noqa: E402

PUBLISHED = ROOT / "results" / "published"
BLOCK = re.compile(r"^<!-- table:(?P<name>[^ >]+) -->\n(?P<body>.*?)^<!-- /table -->$", re.M | re.S)
OPEN = re.compile(r"^<!-- table:(?P<name>[^ >]*) -->$", re.M)
ACTION_FAMILIES = ("action", "action-noise", "action-burst", "gripper-flip", "action-bias", "action-drop",
                   "action-delay", "action-scale")
FAMILY_SEVERITY = 3
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
NO_RUN = "no published run"


# ---------------------------------------------------------------------------------------------------------------
# Reading published runs


def published_runs(published: Path) -> Iterator[tuple[str, RunData]]:
    """(name, run) for every folder of `published` holding a manifest.json, in name order."""
    for folder in sorted(p.parent for p in published.glob("*/manifest.json") if not p.parent.name.startswith(".")):
        yield folder.name, load_run_or_summary(folder)


def read_published(published: Path, name: str) -> RunData | None:
    folder = published / name
    return load_run_or_summary(folder) if (folder / "manifest.json").exists() else None


def backbone_label(run: RunData) -> str:
    name = str((run.manifest.get("backbone") or {}).get("name") or run.protocol.get("backbone"))
    return f"{name} (privileged)" if is_privileged(run) else name


def suite_of(run: RunData) -> str:
    return str(run.protocol.get("suite") or (run.manifest.get("config") or {}).get("suite"))


def command_of(run: RunData) -> str:
    path = run.directory / "COMMAND"
    return path.read_text().strip() if path.exists() else " ".join(run.manifest.get("command") or [])


def paired_cells(entry: dict[str, Any]) -> list[str]:
    """unguarded, guarded, difference [interval, method], won / lost, exact McNemar p of one paired condition."""
    arms, p = entry["arms"], entry.get("paired") or {}
    if not p.get("interval"):
        return [rate_with_errors(arms.get("unguarded")), rate_with_errors(arms.get("guarded")), "-", "-", "-"]
    shown = p["interval"]
    method = "Tango" if shown["method"].startswith("Tango") else "BCa"
    return [rate_with_errors(arms["unguarded"]), rate_with_errors(arms["guarded"]),
            f"{pp(p['difference'])} {interval(*shown['interval'], signed=True)} {method}",
            f"{p['guarded_only']} / {p['unguarded_only']}", pvalue(p["mcnemar"]["p_two_sided"])]


def rate_with_errors(arm: dict[str, Any] | None) -> str:
    """rate_cell, and how many of its episodes ended in an error (they count as failures)."""
    errors = (arm or {}).get("errors") or 0
    return rate_cell(arm) + (f" ({errors} ended in an error)" if errors else "")


def markdown(headers: list[str], rows: list[list[str]], notes: list[str] = ()) -> str:
    def cell(text: str) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    if notes:
        lines += [""] + list(notes)
    return "\n".join(lines)


PAIRED_HEADERS = ["unguarded", "RCRM-guarded", "guarded - unguarded [95%]", "won / lost", "exact McNemar p"]
SOURCE_NOTE = ("Success: k/n = rate [95% Wilson]. Difference in points with the interval `rcrm-harness report` "
               "shows (BCa bootstrap, or Tango's score interval with few discordant pairs or few pairs a task); "
               "won / lost: pairs only the guarded / only the unguarded arm solved.")


# ---------------------------------------------------------------------------------------------------------------
# The tables


def readme_main_job(published: Path) -> str:
    """The README's first command: each stress condition, both arms, paired."""
    run = read_published(published, "readme-main-job")
    headers = ["condition", "backbone", "pairs", *PAIRED_HEADERS]
    if run is None:
        return markdown(headers, [[NO_RUN] + ["-"] * (len(headers) - 1)])
    rows = [[stress_id, backbone_label(run), str((e.get("paired") or {}).get("pairs", "-")), *paired_cells(e)]
            for stress_id, e in run.summary["conditions"].items()]
    return markdown(headers, rows, [f"From results/published/readme-main-job: `{command_of(run)}`. {SOURCE_NOTE}"])


def family_run_name(family: str) -> str:
    return f"scripted-{family}-s{FAMILY_SEVERITY}"


def scripted_action_families(published: Path) -> str:
    """Each action-channel family at severity 3, one published run each."""
    headers = ["stress@3", "backbone", "pairs", *PAIRED_HEADERS]
    rows, missing = [], []
    for family in ACTION_FAMILIES:
        run = read_published(published, family_run_name(family))
        if run is None:
            missing.append(f"`{family}`")
            continue
        for stress_id, e in run.summary["conditions"].items():
            rows.append([f"`{stress_id}`", backbone_label(run), str((e.get("paired") or {}).get("pairs", "-")),
                         *paired_cells(e)])
    if not rows:
        rows = [[NO_RUN] + ["-"] * (len(headers) - 1)]
    notes = [f"From results/published/{family_run_name('FAMILY')} (one run per family, its command in COMMAND). "
             f"{SOURCE_NOTE}"]
    if missing:
        notes.append(f"Not published yet: {', '.join(missing)}.")
    return markdown(headers, rows, notes)


def expert_suites(published: Path) -> str:
    """The scripted expert on the clean condition of each suite (one published run a suite)."""
    headers = ["suite", "backbone", "tasks", "init states a task", "success [95% Wilson]"]
    rows = []
    for suite in SUITES:
        run = read_published(published, f"expert-clean-{suite}")
        if run is None:
            continue
        entry = run.summary["conditions"].get("none")
        if entry is None:
            continue
        for arm_name, arm in entry["arms"].items():
            label = suite if arm_name == "unguarded" else f"{suite} ({arm_name})"
            rows.append([label, backbone_label(run), str(len(run.protocol.get("tasks", []))),
                         str(len(run.protocol.get("inits", []))), rate_with_errors(arm)])
    if not rows:
        rows = [[NO_RUN] + ["-"] * (len(headers) - 1)]
    return markdown(headers, rows, ["From results/published/expert-clean-SUITE (`--stress none --guard off`)."])


def checkpoint_label(run: RunData) -> str:
    """The checkpoint folder's own name and digest (never the machine path it was read from)."""
    options = (run.manifest.get("backbone") or {}).get("options") or {}
    parts = [p for p in str(options.get("path", "")).replace("\\", "/").split("/") if p]
    while parts and parts[-1] in ("pretrained_model", "."):
        parts.pop()
    name = "/".join(parts[-2:]) if parts else "-"
    described = ((run.manifest.get("backbone") or {}).get("loaded") or {}).get("describe") or {}
    digest = described.get("checkpoint_digest")
    return f"{name} ({str(digest)[:12]})" if digest else name


def learned_clean(published: Path) -> str:
    """Every published clean run of a LeRobot policy: per task and arm, success with its Wilson interval."""
    headers = ["run", "suite", "task", "checkpoint", "arm", "success [95% Wilson]"]
    rows = []
    for name, run in published_runs(published):
        if (run.manifest.get("backbone") or {}).get("name") != "lerobot":
            continue
        conditions = run.summary.get("conditions", {})
        if set(conditions) != {"none"}:
            continue
        for arm_name, arm in conditions["none"]["arms"].items():
            for task, counts in arm["per_task"].items():
                rows.append([name, suite_of(run), f"{task} ({counts.get('task_name', '')})", checkpoint_label(run),
                             arm_name, rate_with_errors(counts)])
    if not rows:
        rows = [[NO_RUN] + ["-"] * (len(headers) - 1)]
    return markdown(headers, rows)


def published_index(published: Path) -> str:
    """Every published run (a folder of results/published/): what it ran and whether its records are committed."""
    headers = ["results/published/", "suite", "backbone", "stress", "guard", "episodes", "records"]
    rows = []
    for name, run in published_runs(published):
        conditions = run.summary.get("conditions", {})
        episodes = sum(arm["episodes"] for e in conditions.values() for arm in e["arms"].values())
        rows.append([f"`{name}`", suite_of(run), backbone_label(run),
                     ", ".join(conditions) or "-", str(run.protocol.get("guard") or "off"), str(episodes),
                     "records.jsonl.gz" if (run.directory / "records.jsonl.gz").exists() else "summary only"])
    if not rows:
        rows = [[NO_RUN] + ["-"] * (len(headers) - 1)]
    return markdown(headers, rows)


TABLES: dict[str, Callable[[Path], str]] = {
    "readme-main-job": readme_main_job,
    "scripted-action-families": scripted_action_families,
    "expert-suites": expert_suites,
    "learned-clean": learned_clean,
    "published-runs": published_index,
}


# ---------------------------------------------------------------------------------------------------------------
# Marker blocks in the docs


def documents(root: Path) -> list[Path]:
    return [p for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))] if p.exists()]


def regenerate(text: str, published: Path, where: str, cache: dict[str, str]) -> tuple[str, list[str]]:
    """The text with every block regenerated, and one problem line per block that differed or cannot be made."""
    problems: list[str] = []
    opened = {m.start() for m in OPEN.finditer(text)}
    closed = {m.start() for m in BLOCK.finditer(text)}
    for start in sorted(opened - closed):
        line = text.count("\n", 0, start) + 1
        problems.append(f"{where}:{line}: a table marker without its closing <!-- /table -->")

    def replace(m: re.Match[str]) -> str:
        name, body = m.group("name"), m.group("body")
        line = text.count("\n", 0, m.start()) + 1
        if OPEN.search(body):
            problems.append(f"{where}:{line}: table '{name}' has no closing <!-- /table --> before the next marker")
            return m.group(0)
        if name not in TABLES:
            problems.append(f"{where}:{line}: unknown table '{name}' (known: {', '.join(TABLES)})")
            return m.group(0)
        if name not in cache:
            cache[name] = TABLES[name](published).rstrip("\n") + "\n"
        if body != cache[name]:
            problems.append(f"{where}:{line}: table '{name}' differs from its regeneration")
        return f"<!-- table:{name} -->\n{cache[name]}<!-- /table -->"

    return BLOCK.sub(replace, text), problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 when a block differs from its regeneration")
    mode.add_argument("--write", action="store_true", help="rewrite every block in place")
    mode.add_argument("--show", metavar="NAME", help="print one table")
    mode.add_argument("--list", action="store_true", help="print every table name with its description")
    ap.add_argument("--root", type=Path, default=ROOT, help="where README.md and docs/ are (default: the repository)")
    ap.add_argument("--published", type=Path, default=None, help="published runs (default: ROOT/results/published)")
    args = ap.parse_args()
    published = args.published or args.root / "results" / "published"
    if args.list:
        for name, fn in TABLES.items():
            print(f"{name}: {(fn.__doc__ or '').strip()}")
        return 0
    try:
        if args.show:
            if args.show not in TABLES:
                print(f"published_tables: unknown table '{args.show}' (known: {', '.join(TABLES)})", file=sys.stderr)
                return 2
            print(TABLES[args.show](published))
            return 0
        cache: dict[str, str] = {}
        problems: list[str] = []
        for doc in documents(args.root):
            text = doc.read_text()
            new, found = regenerate(text, published, str(doc.relative_to(args.root)), cache)
            problems += found
            if args.write and new != text:
                doc.write_text(new)
                print(f"published_tables: rewrote {doc.relative_to(args.root)}")
    except RunDirError as exc:
        print(f"published_tables: {exc}", file=sys.stderr)
        return 2
    if args.check and problems:
        print("\n".join(problems))
        print(f"published_tables: {len(problems)} table block(s) out of date or unknown; "
              "regenerate with: .venv/bin/python scripts/published_tables.py --write", file=sys.stderr)
        return 1
    unknown = [p for p in problems if "differs from its regeneration" not in p]
    if args.write and unknown:
        print("\n".join(unknown), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
