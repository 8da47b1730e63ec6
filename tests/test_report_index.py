"""`rcrm-harness report --index DIR`: one page listing every run under DIR, read back after headless Chromium has
laid it out (its DOM and a screenshot). The runs: a real tiny paired run (zero backbone, the report tests' run, with
its report.html), the committed published runs (compressed records, privileged scripted expert), and a folder that
cannot be read."""

from __future__ import annotations

import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
from PIL import Image

from tests.conftest import REPO, run_cli
from tests.report_runs import chromium, real_run

PUBLISHED = REPO / "results" / "published"


class _Rows(HTMLParser):
    """Table rows of the page as lists of cell texts, and every link's href."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[list[str]] = []
        self.links: list[str] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "a":
            self.links.append(dict(attrs).get("href", ""))

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def runs_root(tmp_path: Path) -> Path:
    root = tmp_path / "runs"
    shutil.copytree(real_run(), root / "quick" / "run", ignore=shutil.ignore_patterns("videos", "*.mp4"))
    proc = run_cli("report", str(root / "quick" / "run"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    shutil.copytree(PUBLISHED, root / "published", ignore=shutil.ignore_patterns("report*", "index.html"))
    (root / "broken").mkdir()
    (root / "broken" / "manifest.json").write_text("{ not json")
    return root


def rendered_rows(page: Path) -> _Rows:
    proc = chromium("--dump-dom", page.as_uri())
    assert proc.returncode == 0 and "<table>" in proc.stdout, proc.stderr[-2000:]
    parsed = _Rows()
    parsed.feed(proc.stdout)
    return parsed


def test_index_lists_every_run_under_a_folder_in_headless_chromium(tmp_path):
    root = runs_root(tmp_path)
    proc = run_cli("report", "--index", str(root))
    assert proc.returncode == 0, proc.stderr[-2000:]
    page = root / "index.html"
    published = sorted(p.parent.name for p in PUBLISHED.glob("*/manifest.json"))
    assert f"({len(published) + 2} run(s) under {root})" in proc.stderr
    parsed = rendered_rows(page)
    header, *rows = parsed.rows
    assert header[:6] == ["run", "suite", "backbone", "stress", "guard", "pairs"]
    by_run: dict[str, list[list[str]]] = {}
    for row in rows:
        by_run.setdefault(row[0], []).append(row)
    assert set(by_run) == {"quick/run", "broken"} | {f"published/{name}" for name in published}

    (quick,) = by_run["quick/run"]
    assert quick[1:6] == ["libero_spatial", "zero", "clean", "rcrm", "1"]  # --guard on is RCRM-Guard
    assert quick[9] in ("NON-INFERIOR", "INCONCLUSIVE", "REGRESSION")  # the check's verdict on the clean pairs
    assert "quick/run/report.html" in parsed.links and (root / "quick/run/report.html").exists()

    assert by_run["broken"][0][1].startswith("cannot read: ") and "not valid JSON" in by_run["broken"][0][1]
    for name in published:
        for row in by_run[f"published/{name}"]:
            if row[2].startswith("scripted"):
                assert row[2] == "scripted (privileged)", row
            # no report.html is committed: the cell says how to write one
            assert row[10] == f"rcrm-harness report {root}/published/{name}", row
    main_job = by_run.get("published/readme-main-job")
    if main_job:
        (row,) = main_job
        assert row[3] == "action@3" and row[5] == "30" and row[8].startswith("+")  # paired difference shown

    shot = tmp_path / "index.png"
    done = chromium("--window-size=1400,900", f"--screenshot={shot}", page.as_uri())
    assert shot.exists(), done.stderr[-2000:]
    pixels = np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3).astype(int)
    assert (pixels.std(axis=0) > 20).all()  # drawn, not a blank page


def test_index_of_a_folder_without_runs_and_bad_input(tmp_path):
    proc = run_cli("report", "--index", str(tmp_path))
    assert proc.returncode == 0 and "no run under" in proc.stderr
    assert "no run here (no folder with a manifest.json)" in (tmp_path / "index.html").read_text()
    proc = run_cli("report", "--index", str(tmp_path / "missing"))
    assert proc.returncode == 2 and "not a directory" in proc.stderr
    proc = run_cli("report")
    assert proc.returncode == 2 and "name a RUN_DIR to report on, or --index DIR" in proc.stderr
    proc = run_cli("report", str(tmp_path), "--index", str(tmp_path))
    assert proc.returncode == 2 and "drop the RUN_DIR arguments, or drop --index" in proc.stderr
