"""The result tables of the benchmark scripts: printed on the terminal and, with ``--markdown FILE``, written
as a markdown page fragment that the docs include (docs/benchmarks.md), so the published numbers are always
the output of one run of one command.

A script takes its :class:`Run` first, builds its results as :class:`Table` objects and emits them::

    run = tables.Run.start()
    parser = argparse.ArgumentParser()
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    ...
    run.emit([tables.Table("what was measured", ("case", "symilc", "reference", "ratio"), rows)], args.markdown)

The fragment starts with one line saying the command that made it (script path relative to the project,
its arguments) and the machine it ran on (cores, CPU model, memory); it
names no person and no date. The file is written atomically: a reader (or a build of the docs) sees the
old fragment or the new one, never half of one, and an interrupted run leaves the old one in place.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from symilc.files import write_text

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Table:
    """One result table: a title (what was measured, against what), column names, rows of cells, and notes
    (sentences printed under the table). Cells are strings as they should read; every row has one cell per
    column."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "columns", tuple(self.columns))
        object.__setattr__(self, "rows", tuple(tuple(str(c) for c in row) for row in self.rows))
        object.__setattr__(self, "notes", tuple(self.notes))
        for k, row in enumerate(self.rows):
            if len(row) != len(self.columns):
                raise ValueError(f"Table {self.title!r}: row {k} has {len(row)} cells for {len(self.columns)} "
                                 f"columns {self.columns}; give one cell per column")

    def text(self) -> str:
        """The table for a terminal: columns padded to their widest cell, then the notes."""
        widths = [max(len(c), *(len(r[j]) for r in self.rows)) if self.rows else len(c)
                  for j, c in enumerate(self.columns)]
        line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
        out = [self.title, line(self.columns), line("-" * w for w in widths), *map(line, self.rows)]
        return "\n".join(out + [f"  {n}" for n in self.notes])

    def markdown(self) -> str:
        """The table in markdown: the title in bold, a pipe table (``|`` in cells escaped), the notes as a list."""
        cell = lambda c: c.replace("|", "\\|")  # noqa: E731
        row = lambda cells: "| " + " | ".join(map(cell, cells)) + " |"  # noqa: E731
        out = [f"**{self.title}**", "", row(self.columns), "|" + "---|" * len(self.columns), *map(row, self.rows)]
        if self.notes:
            out += ["", *(f"- {n}" for n in self.notes)]
        return "\n".join(out)


def add_markdown_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--markdown FILE``: also write the result tables as markdown to FILE (atomically)."""
    parser.add_argument("--markdown", metavar="FILE", type=Path, default=None,
                        help="also write the result tables as markdown to FILE (atomically; for docs/benchmarks/)")


def machine() -> str:
    """The machine in a few words: cores, CPU model (from /proc/cpuinfo where there is one, else the platform),
    memory, operating system and Python."""
    model = ""
    try:
        with open("/proc/cpuinfo") as info:
            model = next((line.split(":", 1)[1].strip() for line in info if line.startswith("model name")), "")
    except OSError:
        pass
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    parts = [f"{os.cpu_count() or 1} cores", model]
    try:
        parts.append(f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GB memory")
    except (ValueError, OSError, AttributeError):
        pass
    parts.append(f"{platform.system()} {platform.machine()}, Python {platform.python_version()}")
    return ", ".join(parts)


def command_line(argv: Sequence[str]) -> str:
    """``argv`` (a script and its arguments) as a command to type from the project's folder: the script and
    any absolute path inside the project relative to it, so the line names no folder of the machine."""

    def relative(arg: str, always: bool = False) -> str:
        path = Path(arg)
        if always or path.is_absolute():
            try:
                return str(path.resolve().relative_to(ROOT))
            except ValueError:
                return arg
        return arg

    return shlex.join(["python", *(relative(a, always=k == 0) for k, a in enumerate(argv))])


def write_markdown(path: Path, tables: Sequence[Table], command: str) -> Path:
    """Write ``tables`` to ``path`` as markdown under a line naming ``command`` and the :func:`machine`;
    atomically (``symilc.files.write_text``: a temporary file in the same folder, then a rename). Returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "\n\n".join([f"Made by `{command}` on {machine()}.", *(t.markdown() for t in tables)]) + "\n"
    write_text(path, text)   # atomically, with the usual permissions
    return path


@dataclass(frozen=True)
class Run:
    """One run of a benchmark script: its command line (the header of the tables it writes)."""

    argv: tuple[str, ...]

    @classmethod
    def start(cls, argv: Sequence[str] | None = None) -> Run:
        """This run: ``argv`` (default: ``sys.argv``)."""
        return cls(tuple(sys.argv if argv is None else argv))

    def emit(self, tables: Sequence[Table], markdown: Path | None) -> None:
        """Print ``tables`` and, when ``markdown`` is a path, write them there (:func:`write_markdown`) under
        this run's command and machine, and say so."""
        for table in tables:
            print(f"\n{table.text()}")
        if markdown is not None:
            written = write_markdown(markdown, tables, command_line(self.argv))
            print(f"\nwrote {written}")
