"""The tables docs/results.md quotes from `codesign study` are the ones the command makes from the
committed per-target data: every line between
``<!-- codesign study --data FILE [--gradient-cost C] [--baseline FILE] -->``
and ``<!-- end -->`` must be a line of the tables built from FILE."""

import pathlib
import re

import pytest

from experiments.study import load, markdown, tables

ROOT = pathlib.Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"<!-- codesign study --data (\S+)(?: --gradient-cost (\S+))?(?: --baseline (\S+))? -->\n(.*?)"
                   r"<!-- end -->", re.S)


def _blocks():
    return BLOCK.findall((ROOT / "docs" / "results.md").read_text())


def test_results_md_quotes_study_tables():
    assert _blocks(), "docs/results.md quotes no `codesign study` table"


@pytest.mark.parametrize("data, cost, baseline, block", _blocks())
def test_every_quoted_line_is_what_the_command_makes(data, cost, baseline, block):
    record = tables(load(ROOT / data), float(cost) if cost else 4.0, load(ROOT / baseline) if baseline else None)
    made = set(markdown(record, data, baseline or None).splitlines())
    quoted = [line for line in block.splitlines() if line.strip()]
    assert quoted
    missing = [line for line in quoted if line not in made]
    assert not missing, f"{len(missing)} quoted lines differ from `codesign study --data {data}`: {missing[:3]}"
