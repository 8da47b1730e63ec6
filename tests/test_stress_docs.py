"""The documented severity tables are the ones the stressors use, and the README section lists every built-in."""

from __future__ import annotations

import inspect
import re

import pytest

from harness.stress.builtin import BUILTIN_STRESSORS
from tests.conftest import REPO


def doc_table(cls) -> dict[int, dict[str, float]]:
    """The severity table written in a stressor's docstring, as {level: {param: value}} (numeric cells only)."""
    lines = [ln.strip() for ln in inspect.getdoc(cls).splitlines() if ln.strip().startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]
    out: dict[int, dict[str, float]] = {level: {} for level in range(6)}
    if header[1:] == [str(i) for i in range(6)]:  # one row per parameter
        for row in rows:
            name = re.sub(r"\s*\(.*\)$", "", row[0]).split(" ")[0]
            for level, cell in enumerate(row[1:]):
                value = re.match(r"^-?[\d.]+", cell)
                if value:
                    out[level][name] = float(value.group())
    else:  # one row per level
        names = [re.sub(r"\s*\(.*\)$", "", h) for h in header[1:]]
        for row in rows:
            for name, cell in zip(names, row[1:]):
                if re.fullmatch(r"-?[\d.]+", cell):
                    out[int(row[0])][name] = float(cell)
    return out


@pytest.mark.parametrize("cls", BUILTIN_STRESSORS, ids=lambda c: c.name)
def test_docstring_severity_table_matches_the_code(cls):
    if all(values == {"level": level} for level, values in cls.severities.items()):
        # severity = level: the docstring tabulates what each level says or does
        rows = [ln.strip() for ln in inspect.getdoc(cls).splitlines() if ln.strip().startswith("|")]
        assert len(rows) in (3, 8), cls.name
        return
    documented = doc_table(cls)
    checked = 0
    for level, values in cls.severities.items():
        for name, value in values.items():
            if name in documented[level]:
                assert documented[level][name] == pytest.approx(float(value)), (level, name)
                checked += 1
    assert checked >= 6, f"{cls.name}: its docstring documents no severity column"


def test_stressors_readme_lists_every_builtin():
    text = (REPO / "docs" / "stressors.md").read_text()
    for cls in BUILTIN_STRESSORS:
        assert f"#### `{cls.name}`" in text, cls.name
        assert inspect.getdoc(cls) in text, f"{cls.name}: docs/stressors.md is out of date"
