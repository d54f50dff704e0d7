"""The README's "your own plant" walkthrough, run as written: the model file and the commands are read
out of README.md, every command runs through ``symilc.cli.main`` in a temporary folder and must exit
with the status the README states, and the report it writes is checked for typeset formulas (no ASCII
math) and for missing glyphs (no replacement characters)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pypdf
import pytest

from symilc.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


def walkthrough() -> tuple[str, list[tuple[list[str], int]], dict[int, str]]:
    """(the model file, [(argv, exit status)], {step: the output the README shows})."""
    text = README.read_text()
    model = re.search(r"<!-- walkthrough: two_tank.py -->\s*```python\n(.*?)```", text, re.S).group(1)
    block = re.search(r"<!-- walkthrough: commands -->\s*```\n(.*?)```", text, re.S).group(1)
    steps = []
    for line in block.splitlines():
        command, _, comment = line.partition("#")
        if command.strip():
            status = re.search(r"exit (\d)", comment)
            assert status, f"the README gives no exit status for: {line}"
            argv = shlex.split(command)
            assert argv[0] == "symilc"
            steps.append((argv[1:], int(status.group(1))))
    shown = {int(m.group(1)): m.group(2) for m in
             re.finditer(r"<!-- walkthrough: output (\d) -->\s*```\n(.*?)```", text, re.S)}
    return model, steps, shown


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """Every step of the walkthrough, run once: [(argv, expected status, status, stdout)] and the folder."""
    import contextlib
    import io
    import os

    folder = tmp_path_factory.mktemp("walkthrough")
    model, steps, _ = walkthrough()
    (folder / "two_tank.py").write_text(model)
    out = []
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        for argv, expected in steps:
            stdout, stderr = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
                status = main(argv + ["--quiet"])
            out.append((argv, expected, status, stdout.getvalue() + stderr.getvalue()))
    finally:
        os.chdir(cwd)
    return out, folder


def test_the_walkthrough_covers_the_four_steps():
    _, steps, shown = walkthrough()
    commands = [argv[0] for argv, _ in steps]
    for command in ("verify", "synthesize", "learn", "report"):
        assert command in commands
    assert len(shown) == len(steps)


def test_every_step_exits_as_the_readme_says(ran):
    for argv, expected, status, output in ran[0]:
        assert status == expected, (argv, output)


def test_every_step_prints_what_the_readme_shows(ran):
    """The headline of every step's output, as the README prints it (the numbers to 3 digits)."""
    _, _, shown = walkthrough()
    for step, (argv, _, _, output) in enumerate(ran[0], start=1):
        for line in shown[step].splitlines():
            line = line.strip()
            if line and line != "...":
                assert line in output, (argv, line, output)


def test_the_report_typesets_its_formulas_and_has_every_glyph(ran):
    path = ran[1] / "two_tank.pdf"
    text = "\n".join(page.extract_text() for page in pypdf.PdfReader(path).pages)
    assert "\ufffd" not in text                         # no replacement character: every glyph is there
    for ascii_math in ("||", "x_d", "Itilde", "M^k", "rho(t)", "sup rho", "tau2", "0.666666"):
        assert ascii_math not in text, ascii_math
    for typeset in ("‖𝑀𝑘‖2 < 1", "𝑥𝑑", "𝜌(𝑡)", "√"):   # the formulas, as typst sets them
        assert typeset in text, typeset
