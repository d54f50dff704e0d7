"""The benchmark tables (benchmarks/tables.py) and the docs page that includes them: a table rendered by the
docs' own markdown engine gives back its cells, the file is written atomically under a line naming the command
and the machine, and every table the page includes is made by the `make bench-docs` command its header names."""

from __future__ import annotations

import importlib.util
import os
import platform
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import markdown
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("benchmark_tables", ROOT / "benchmarks" / "tables.py")
tables = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = tables
spec.loader.exec_module(tables)

INCLUDE = re.compile(r'^--8<-- "(docs/benchmarks/[\w-]+\.md)"$', re.M)


class Cells(HTMLParser):
    """The text of every <th>/<td> of an HTML table, row by row."""

    def __init__(self):
        super().__init__()
        self.rows, self._cell = [], None

    def handle_starttag(self, tag, attrs):
        if tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self._cell = ""

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.rows[-1].append(self._cell)
            self._cell = None


def test_a_table_rendered_by_the_docs_markdown_gives_back_its_cells():
    rows = [("sup|e| after 300", "3.4e-4", "1e-3", "0.34"), ("rho*", "0.5", "-", "-")]
    table = tables.Table("title", ("case", "measured", "goal", "measured / goal"), rows, ("a note",))
    html = markdown.markdown(table.markdown(), extensions=["tables"])
    parsed = Cells()
    parsed.feed(html)
    assert parsed.rows == [["case", "measured", "goal", "measured / goal"], *map(list, rows)]
    assert "<li>a note</li>" in html and "<strong>title</strong>" in html


def test_a_row_with_the_wrong_number_of_cells_is_refused_with_its_index():
    with pytest.raises(ValueError, match=r"row 1 has 1 cells for 2 columns"):
        tables.Table("t", ("a", "b"), [("1", "2"), ("3",)])


def test_the_terminal_text_pads_every_column_to_its_widest_cell():
    text = tables.Table("t", ("a", "bb"), [("long cell", "1")]).text().splitlines()
    assert text[1].index("bb") == text[3].index("1") == len("long cell") + 2


def test_the_file_is_written_atomically_under_the_command_and_the_machine(tmp_path, monkeypatch):
    target = tmp_path / "out" / "x.md"
    argv = [str(ROOT / "benchmarks" / "x.py"), "--samples", "3", "--markdown", str(ROOT / "docs" / "x.md")]
    tables.write_markdown(target, [tables.Table("t", ("a",), [("1",)])], tables.command_line(argv))
    first = target.read_text().splitlines()[0]
    assert first.startswith("Made by `python benchmarks/x.py --samples 3 --markdown docs/x.md` on "
                            f"{os.cpu_count()} cores, ")
    assert first.endswith(f"Python {platform.python_version()}.")     # the machine, and nothing about its load
    assert str(ROOT) not in first and os.environ.get("USER", "\0") not in first
    assert sorted(p.name for p in target.parent.iterdir()) == ["x.md"]      # no temporary file left
    assert oct(target.stat().st_mode & 0o777) == oct(0o644)

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(tables.os, "replace", interrupted)
    before = target.read_text()
    with pytest.raises(KeyboardInterrupt):
        tables.write_markdown(target, [tables.Table("new", ("a",), [("2",)])], "python y.py")
    assert target.read_text() == before                                     # the old table stays whole
    assert sorted(p.name for p in target.parent.iterdir()) == ["x.md"]


def test_the_machine_names_the_cpu_model_of_proc_cpuinfo():
    info = Path("/proc/cpuinfo")
    if not info.is_file():
        pytest.skip("no /proc/cpuinfo here")
    model = next(line.split(":", 1)[1].strip() for line in info.read_text().splitlines()
                 if line.startswith("model name"))
    assert f"{os.cpu_count()} cores, {model}, " in tables.machine()


def test_every_table_on_the_page_is_made_by_the_make_target_its_header_names():
    """The page includes each generated file, each generated file is on the page, and its first line names the
    very command `make bench-docs` runs for it (so `make bench-docs` regenerates what is published)."""
    included = INCLUDE.findall((ROOT / "docs" / "benchmarks.md").read_text())
    generated = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs" / "benchmarks").glob("*.md"))
    assert sorted(included) == generated and len(set(included)) == len(included)
    makefile = (ROOT / "Makefile").read_text()
    recipe = re.search(r"^bench-docs:.*\n((?:\t.*\n)+)", makefile, re.M).group(1)
    commands = [line.strip().replace("$(BIN)/python", "python") for line in recipe.splitlines()]
    made_by = {}
    for name in generated:
        first = (ROOT / name).read_text().splitlines()[0]
        made_by[name] = re.match(r"Made by `([^`]+)` on ", first).group(1)
        assert made_by[name].endswith(f"--markdown {name}"), (name, made_by[name])
    assert sorted(made_by.values()) == sorted(commands)
