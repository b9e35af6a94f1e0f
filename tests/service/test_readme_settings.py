"""The configuration tables of the README and of docs/service-internals.md
state the defaults the service really has.

Each row names one or more settings and, in the same order, their defaults;
a default written as a number or a literal is compared with the Settings
field's default; descriptive ones ("number of cores", "unset", "none") are
checked for being derived or unset.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from floclab.service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
UNSET = {"unset", "none", "[]"}
DERIVED = {"number of cores", "cpu count"}


def _readme_rows():
    for line in (ROOT / "README.md").read_text().splitlines():
        if line.startswith("| `FLOCLAB_"):
            names_cell, defaults_cell = (c.strip() for c in line.strip("|").split("|")[:2])
            names = [n.lower() for n in re.findall(r"`FLOCLAB_([A-Z_]+)`", names_cell)]
            yield "README", names, [d.strip().strip("`") for d in defaults_cell.split(",")]


def _internals_rows():
    text = (ROOT / "docs" / "service-internals.md").read_text()
    table = text.split("## Settings (FLOCLAB_*)", 1)[1].split("\n## ", 1)[0]
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| ") and cells[0] not in ("name",) and re.match(r"[a-z_]", cells[0]):
            names = [n.strip() for n in cells[0].split(",")]
            yield "service-internals", names, [d.strip().strip("`") for d in cells[1].split(",")]


ROWS = list(_readme_rows()) + list(_internals_rows())


def test_both_tables_are_found():
    # a rewrite of a table that this parser no longer reads must fail here,
    # not pass with nothing compared
    for doc, least in (("README", 15), ("service-internals", 20)):
        assert sum(len(names) for d, names, _ in ROWS if d == doc) >= least, doc


@pytest.mark.parametrize("doc,names,defaults", ROWS, ids=lambda v: str(v)[:40])
def test_each_stated_default_is_the_settings_default(doc, names, defaults, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for var in list(os.environ):
        if var.startswith("FLOCLAB_"):
            monkeypatch.delenv(var)
    settings = Settings()
    assert len(defaults) == len(names), f"{doc}: {len(defaults)} defaults for {names}"
    for name, stated in zip(names, defaults):
        actual = getattr(settings, name)
        field = Settings.model_fields[name]
        if stated in UNSET:
            assert actual in (None, "", []), (doc, name, actual)
        elif stated in DERIVED:
            assert field.default_factory is not None, (doc, name)
        elif re.fullmatch(r"\d+(\.\d+)?(e\d+)?", stated):
            assert float(actual) == float(stated), (doc, name, actual)
        elif "<" in stated:  # a template such as sqlite:///<data_dir>/floclab.sqlite
            pattern = re.escape(stated).replace(re.escape("<data_dir>"), ".+")
            assert re.fullmatch(pattern, str(actual)), (doc, name, actual)
        elif stated.startswith("./"):  # a path relative to the working folder
            assert Path(actual).resolve() == Path(stated).resolve(), (doc, name, actual)
        else:
            assert str(actual) == stated, (doc, name, actual)
