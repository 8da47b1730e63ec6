"""Reading the published runs (results/published/) and the cells every generated table shares.

Imported by scripts/published_tables.py and the table modules beside it (scripts/sample_tables.py).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from harness.report.blocks import interval, pp, pvalue, rate_cell  # noqa: E402
from harness.report.data import RunData, load_run_or_summary  # noqa: E402
from harness.report.index import is_privileged  # noqa: E402

NO_RUN = "no published run"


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


def checkpoint_label(run: RunData) -> str:
    """The checkpoint folder's own name and digest (never the machine path it was read from)."""
    options = (run.manifest.get("backbone") or {}).get("options") or {}
    parts = [p for p in str(options.get("path", "")).replace("\\", "/").split("/") if p]
    while parts and parts[-1] in ("pretrained_model", "."):
        parts.pop()
    name = "/".join(parts[-2:]) if parts else "-"
    described = ((run.manifest.get("backbone") or {}).get("loaded") or {}).get("describe") or {}
    digest = described.get("checkpoint_digest")
    if isinstance(digest, dict):  # {"sha256", "bytes", "files"} over the checkpoint folder
        digest = digest.get("sha256")
    return f"{name} ({str(digest)[:12]})" if digest else name
