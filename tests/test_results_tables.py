"""The tables docs/results.md quotes are the ones the commands make from the committed data: every
line between a marker and ``<!-- end -->`` must be a line of that command's output, and every
marker's command one that `codesign results` remakes.

    <!-- codesign study --data FILE[,FILE...] [--gradient-cost C] [--baseline FILE] -->
    <!-- codesign paper-points --data FILE[,FILE...] [--gradient-cost C] -->
    <!-- codesign sensitivity --data FILE -->
    <!-- codesign tune --out FOLDER -->   (the summary of the tuned-settings files there)
"""

import functools
import pathlib
import re

import pytest

from experiments import paper_points, sensitivity
from experiments.results_tables import TABLES, TUNED_SETTINGS
from experiments.study import load, markdown, tables
from experiments.tune import summary_markdown

ROOT = pathlib.Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"<!-- codesign (study|paper-points|sensitivity|tune) (.*?) -->\n(.*?)<!-- end -->", re.S)


def _blocks():
    return BLOCK.findall((ROOT / "docs" / "results.md").read_text())


def _options(text: str) -> dict:
    words = text.split()
    assert len(words) % 2 == 0 and all(w.startswith("--") for w in words[::2]), text
    return {k[2:]: v for k, v in zip(words[::2], words[1::2])}


def _files(option: str) -> list:
    return [ROOT / name for name in option.split(",")]


@functools.lru_cache(maxsize=None)
def _made(command: str, options: str) -> frozenset:
    o = _options(options)
    if command == "study":
        cost = float(o.get("gradient-cost", 4.0))
        record = tables(load(_files(o["data"])), cost, load(_files(o["baseline"])) if "baseline" in o else None)
        text = markdown(record, o["data"], o.get("baseline"), cost)
    elif command == "paper-points":
        cost = float(o.get("gradient-cost", 4.0))
        text = paper_points.markdown(paper_points.paper_points(load(_files(o["data"])), cost), o["data"], cost)
    elif command == "sensitivity":
        assert set(o) == {"data"}, options  # codesign results makes them at the default threshold
        text = sensitivity.markdown(o["data"], sensitivity.SensitivityArgs().threshold)[0]
    else:
        text = summary_markdown(ROOT / o["out"])
    return frozenset(text.splitlines())


def test_results_md_quotes_every_command():
    assert {command for command, _, _ in _blocks()} == {"study", "paper-points", "sensitivity", "tune"}


def test_every_quoted_command_is_one_that_codesign_results_remakes():
    remade = {(t.command, t.data, t.baseline, t.gradient_cost) for t in TABLES}
    for command, options, _ in _blocks():
        o = _options(options)
        if command == "tune":
            assert o["out"] == TUNED_SETTINGS
            continue
        key = (command, o["data"], o.get("baseline"), float(o.get("gradient-cost", 4.0)))
        assert key in remade, f"`codesign {command} {options}` is not among experiments/results_tables.py's TABLES"
    for table in TABLES:  # and each has its committed output
        name = {"study": "study.md", "sensitivity": "sensitivity.md"}.get(table.command, "paper_points.md")
        assert (ROOT / table.out / name).exists(), table


@pytest.mark.parametrize("command, options, block", _blocks())
def test_every_quoted_line_is_what_the_command_makes(command, options, block):
    quoted = [line for line in block.splitlines() if line.strip()]
    assert quoted
    missing = [line for line in quoted if line not in _made(command, options)]
    assert not missing, f"{len(missing)} quoted lines differ from `codesign {command} {options}`: {missing[:3]}"
