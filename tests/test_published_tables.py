"""scripts/published_tables.py: every table block in README.md and docs/*.md equals its regeneration from
results/published/, and the check says no to an edited number, an unknown table and an unclosed marker;
scripts/publish_run.py: a published run reads back (compressed records) with its own statistics.

No simulation: the published runs are read as committed, and publish_run is exercised on a constructed run.
"""

from __future__ import annotations

import gzip
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.results.records import write_json_atomic
from harness.report.data import RunDirError, load_run
from tests.conftest import REPO
from tests.report_runs import manifest, paired_records, write_run

SCRIPT = REPO / "scripts" / "published_tables.py"
PUBLISH = REPO / "scripts" / "publish_run.py"
PUBLISHED = REPO / "results" / "published"
BLOCK = re.compile(r"<!-- table:(?P<name>[^ >]+) -->\n(?P<body>.*?)<!-- /table -->", re.S)


def tables(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=REPO)


def tables_module():
    """scripts/published_tables.py imported as a module (its registry and table functions)."""
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import published_tables
    finally:
        sys.path.remove(str(REPO / "scripts"))
    return published_tables


def docs_copy(tmp_path: Path) -> Path:
    """README.md and docs/*.md copied to a temporary root (the published runs stay where they are)."""
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    shutil.copy(REPO / "README.md", root / "README.md")
    for doc in (REPO / "docs").glob("*.md"):
        shutil.copy(doc, root / "docs" / doc.name)
    return root


def with_block(root: Path, name: str = "readme-main-job") -> str:
    """The copy's README with at least one `name` block, regenerated; returns its text."""
    readme = root / "README.md"
    if f"<!-- table:{name} -->" not in readme.read_text():
        readme.write_text(readme.read_text() + f"\n<!-- table:{name} -->\n<!-- /table -->\n")
    done = tables("--write", "--root", root, "--published", PUBLISHED)
    assert done.returncode == 0, done.stdout + done.stderr
    return readme.read_text()


def test_every_published_table_in_the_tree_equals_its_regeneration():
    done = tables("--check")
    assert done.returncode == 0, done.stdout + done.stderr


def test_editing_one_number_in_a_readme_table_fails_the_check(tmp_path):
    root = docs_copy(tmp_path)
    text = with_block(root)
    assert tables("--check", "--root", root, "--published", PUBLISHED).returncode == 0
    m = BLOCK.search(text)
    body = m.group("body")
    row = next(line for line in body.splitlines() if line.startswith("|") and re.search(r"\d+/\d+", line))
    k, n = map(int, re.search(r"(\d+)/(\d+)", row).groups())
    edited_row = row.replace(f"{k}/{n}", f"{(k + 1) % (n + 1)}/{n}", 1)
    (root / "README.md").write_text(text.replace(row, edited_row, 1))
    done = tables("--check", "--root", root, "--published", PUBLISHED)
    assert done.returncode == 1
    line = text.count("\n", 0, m.start()) + 1
    assert f"README.md:{line}: table '{m.group('name')}' differs from its regeneration" in done.stdout
    # --write puts the number back
    assert tables("--write", "--root", root, "--published", PUBLISHED).returncode == 0
    assert (root / "README.md").read_text() == text


def test_an_unknown_table_name_and_an_unclosed_marker_fail_the_check(tmp_path):
    root = docs_copy(tmp_path)
    doc = root / "docs" / "report.md"
    doc.write_text(doc.read_text() + "\n<!-- table:no-such-table -->\n| a |\n<!-- /table -->\n")
    done = tables("--check", "--root", root, "--published", PUBLISHED)
    assert done.returncode == 1 and "docs/report.md:" in done.stdout
    assert "unknown table 'no-such-table' (known: readme-main-job," in done.stdout
    assert tables("--write", "--root", root, "--published", PUBLISHED).returncode == 1  # --write cannot fix it
    doc.write_text(doc.read_text().replace("<!-- table:no-such-table -->\n| a |\n<!-- /table -->\n",
                                           "<!-- table:readme-main-job -->\n| a |\n"))
    done = tables("--check", "--root", root, "--published", PUBLISHED)
    assert done.returncode == 1 and "a table marker without its closing <!-- /table -->" in done.stdout


def test_privileged_runs_say_so_in_every_table_that_shows_them():
    pt = tables_module()
    shown = 0
    for name, fn in pt.TABLES.items():
        text = fn(PUBLISHED)
        for row in text.splitlines()[2:]:
            if row.startswith("| ") and "scripted" in row:
                assert "scripted (privileged)" in row, (name, row)
                shown += 1
    assert shown, "no published table shows the scripted expert"
    assert "| no published run |" in pt.learned_clean(PUBLISHED / "does-not-exist")


# -- publish_run: compressed records read back with the same statistics ----------------------------------------


def constructed_run(directory: Path) -> Path:
    from harness.results.summary import summarize

    recs = paired_records(np.random.default_rng(7), tasks=range(3), inits=range(4), p_unguarded=lambda t: 0.5,
                          rescue=0.3, harm=0.0, run_id=directory.name)
    run = write_run(directory, recs, manifest(directory.name, tasks=range(3), inits=range(4)))
    write_json_atomic(run / "summary.json", summarize(recs) | {"run_id": directory.name})
    return run


def publish(run: Path, name: str, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(PUBLISH), str(run), name, "--published", str(out), *extra],
                          capture_output=True, text=True, timeout=300, cwd=REPO)


def test_a_published_run_reads_back_from_its_compressed_records(tmp_path):
    run = constructed_run(tmp_path / "runs" / "demo")
    done = publish(run, "demo", tmp_path / "published")
    assert done.returncode == 0, done.stderr
    dest = tmp_path / "published" / "demo"
    assert sorted(p.name for p in dest.iterdir()) == ["COMMAND", "PUBLISHED.json", "manifest.json",
                                                      "records.jsonl.gz", "summary.json"]
    assert (dest / "COMMAND").read_text().strip().endswith("--out runs/demo")
    again, original = load_run(dest), load_run(run)
    assert again.summary == original.summary and len(again.records) == 24
    # a corrupt archive is one clear line, not a traceback
    (dest / "records.jsonl.gz").write_bytes(gzip.compress(b"{}")[:-6])
    with pytest.raises(RunDirError, match="records.jsonl.gz: not a readable gzip file"):
        load_run(dest)


def test_publish_run_refuses_a_renamed_run_and_keeps_only_the_summary_of_a_large_one(tmp_path):
    run = constructed_run(tmp_path / "runs" / "demo")
    done = publish(run, "other", tmp_path / "published")
    assert done.returncode == 2 and "differs from the run directory's name 'demo'" in done.stderr
    done = publish(run, "demo", tmp_path / "published", "--max-mb", "0.0001")
    assert done.returncode == 0, done.stderr
    dest = tmp_path / "published" / "demo"
    assert not (dest / "records.jsonl.gz").exists()
    assert json.loads((dest / "PUBLISHED.json").read_text())["records"].startswith("no records")
    pt = tables_module()
    assert "summary only" in pt.published_index(tmp_path / "published")
    # a summary that its records do not give is refused
    summary = json.loads((run / "summary.json").read_text())
    summary["conditions"]["none"]["arms"]["guarded"]["successes"] += 1
    write_json_atomic(run / "summary.json", summary)
    done = publish(run, "demo", tmp_path / "published")
    assert done.returncode == 2 and "differs from the statistics its records give" in done.stderr


def test_learned_clean_lists_a_lerobot_run_by_checkpoint_name_not_by_its_path(tmp_path):
    run = constructed_run(tmp_path / "runs" / "learned-t0")
    m = json.loads((run / "manifest.json").read_text())
    m["backbone"] |= {"name": "lerobot", "options": {"path": "/home/someone/ckpt/t0/checkpoints/003000/pretrained_model"},
                      "loaded": {"describe": {"checkpoint_digest": "abcdef0123456789"}}}
    write_json_atomic(run / "manifest.json", m)
    assert publish(run, "learned-t0", tmp_path / "published").returncode == 0
    pt = tables_module()
    rows = pt.learned_clean(tmp_path / "published").splitlines()[2:]
    assert len(rows) == 2 * 3  # both arms, three tasks
    assert rows[0].startswith("| learned-t0 | libero_spatial | 0 (task_0) | checkpoints/003000 (abcdef012345) | ")
    assert "/home/someone" not in "\n".join(rows)
