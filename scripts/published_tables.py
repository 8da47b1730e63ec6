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
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from harness.report.data import RunData, RunDirError  # noqa: E402
from published_io import (  # noqa: E402
    NO_RUN, PAIRED_HEADERS, SOURCE_NOTE, backbone_label, checkpoint_label, command_of, markdown, paired_cells,
    published_runs, rate_with_errors, read_published, suite_of,
)
import sample_tables  # noqa: E402

PUBLISHED = ROOT / "results" / "published"
BLOCK = re.compile(r"^<!-- table:(?P<name>[^ >]+) -->\n(?P<body>.*?)^<!-- /table -->$", re.M | re.S)
OPEN = re.compile(r"^<!-- table:(?P<name>[^ >]*) -->$", re.M)
ACTION_FAMILIES = ("action", "action-noise", "action-burst", "gripper-flip", "action-bias", "action-drop",
                   "action-delay", "action-scale")
FAMILY_SEVERITY = 3
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")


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


def learned_action_families(published: Path) -> str:
    """RCRM-Guard on a learned policy under a stress family: every published paired run of a LeRobot policy under
    stress (the sample guard's runs are in its own tables)."""
    headers = ["stress", "policy", "pairs", *PAIRED_HEADERS]
    rows = []
    for name, run in published_runs(published):
        guard = (run.manifest.get("guard") or {}).get("name")
        if (run.manifest.get("backbone") or {}).get("name") != "lerobot" or guard in (None, "sample"):
            continue
        for stress_id, e in run.summary["conditions"].items():
            if stress_id != "none":
                rows.append([f"`{stress_id}` (`{name}`)", checkpoint_label(run),
                             str((e.get("paired") or {}).get("pairs", "-")), *paired_cells(e)])
    if not rows:
        rows = [[NO_RUN] + ["-"] * (len(headers) - 1)]
    return markdown(headers, rows, [f"Each run's command is in its COMMAND; the guard is calibrated on fresh "
                                    f"placements of the same checkpoint. {SOURCE_NOTE}"])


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


def learned_clean(published: Path) -> str:
    """Every published clean run of a LeRobot policy: per task and arm, success with its Wilson interval."""
    headers = ["run", "suite", "task", "checkpoint", "arm", "success [95% Wilson]"]
    rows = []
    # An unguarded arm reused by several runs, or one whose pairs another shown arm holds, is shown once.
    arms_of = [(checkpoint_label(run), frozenset(r.pair_key for r in run.records if r.arm == "unguarded"))
               for _name, run in published_runs(published)]
    shown: set[tuple[str, frozenset[str]]] = set()
    for name, run in published_runs(published):
        if (run.manifest.get("backbone") or {}).get("name") != "lerobot":
            continue
        conditions = run.summary.get("conditions", {})
        if set(conditions) != {"none"}:
            continue
        sample = (run.manifest.get("guard") or {}).get("name") == "sample"
        for arm_name, arm in conditions["none"]["arms"].items():
            if sample and arm_name == "guarded":
                continue  # a selector's arm: the sample-guard tables show it beside its controls
            pairs = frozenset(r.pair_key for r in run.records if r.arm == arm_name)
            if arm_name == "unguarded" and pairs and ((checkpoint_label(run), pairs) in shown or any(
                    c == checkpoint_label(run) and pairs < other for c, other in arms_of)):
                continue
            if arm_name == "unguarded":
                shown.add((checkpoint_label(run), pairs))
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
    "learned-action-families": learned_action_families,
    "learned-clean": learned_clean,
    "published-runs": published_index,
    **sample_tables.TABLES,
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
