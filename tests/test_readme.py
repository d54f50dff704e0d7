"""The README, run as written: every code block in a fresh temporary folder, in the order it appears.

- ```python title="FILE"``` blocks are written to FILE;
- ```console``` blocks: each ``$ symilc ...`` line runs through ``symilc.cli.main`` and must exit with the
  status its ``# exit N`` comment states; the lines below it must appear in its output (``...`` skips);
- ```python``` blocks without a title are executed;
- ```bash``` blocks (the install) are checked, not run: every command they name exists (python3, pip's
  project file, the ``symilc`` entry point), because installing the dependencies takes minutes (the
  wheel itself is built and installed by tests/test_reproduce.py).

Every file the README mentions must be in the project or be written by the README's own commands. The
report the walkthrough writes is checked for typeset formulas and for missing glyphs."""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import tomllib
from pathlib import Path

import pypdf
import pytest

from symilc.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCK = re.compile(r"^```(\w*)([^\n]*)\n(.*?)^```", re.S | re.M)
FILE_MENTION = re.compile(r"(?<![\w/.-])((?:[\w-]+/)*[\w-]+\.(?:py|md|toml|json|pdf|png|csv|npz|yml|txt))\b")


def blocks() -> list[tuple[str, str, str]]:
    """[(language, info after the language, body)] of every fenced block, in order."""
    return [(m.group(1), m.group(2).strip(), m.group(3)) for m in BLOCK.finditer(README.read_text())]


def run_console(body: str) -> list[tuple[list[str], int, int, str, list[str]]]:
    """Each ``$`` command of a console block: (argv, stated exit, exit, output, the lines shown below it)."""
    out, current = [], None
    for line in body.splitlines():
        if line.startswith("$ "):
            command, _, comment = line[2:].partition("#")
            stated = re.search(r"exit (\d)", comment)
            assert stated, f"the README gives no exit status for: {line}"
            current = [shlex.split(command), int(stated.group(1)), []]
            out.append(current)
        elif current is not None:
            current[2].append(line)
    ran = []
    for argv, stated, shown in out:
        assert argv[0] == "symilc", argv
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            status = main(argv[1:] + ["--quiet"])
        ran.append((argv, stated, status, stdout.getvalue() + stderr.getvalue(), shown))
    return ran


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """Every block run once in a fresh folder: the console commands' results and the folder."""
    folder = tmp_path_factory.mktemp("readme")
    commands = []
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        for language, info, body in blocks():
            title = re.search(r'title="([^"]+)"', info)
            if language == "python" and title:
                (folder / title.group(1)).write_text(body)
            elif language == "python":
                with contextlib.redirect_stdout(io.StringIO()):
                    exec(compile(body, "README.md", "exec"), {"__name__": "readme"})
            elif language == "console":
                commands += run_console(body)
            else:
                assert language == "bash", f"a README block of language {language!r}: give it a runnable language"
    finally:
        os.chdir(cwd)
    return commands, folder


def test_the_readme_is_short():
    assert len(README.read_text().splitlines()) <= 210


def test_every_command_exits_as_the_readme_says(ran):
    for argv, stated, status, output, _ in ran[0]:
        assert status == stated, (argv, output)


def test_every_command_prints_what_the_readme_shows(ran):
    for argv, _, _, output, shown in ran[0]:
        for line in shown:
            if line.strip() and line.strip() != "...":
                assert line.strip() in output, (argv, line, output)


def next_steps(output: str) -> set[tuple[str, ...]]:
    """The commands of the "next: COMMAND   # why" lines in ``output``."""
    return {tuple(shlex.split(line[len("next: "):].split("   #")[0])) for line in output.splitlines()
            if line.startswith("next: ")}


def without(argv: list[str], *options: str) -> tuple[str, ...]:
    """``argv`` without the given options and their values."""
    out, skip = [], False
    for word in argv:
        if skip:
            skip = False
        elif word in options:
            skip = True
        else:
            out.append(word)
    return tuple(out)


def test_every_next_step_the_readme_takes_is_one_the_tool_printed(ran):
    """The walkthrough follows the tool: every command after the first is a "next:" line printed before it,
    up to the options --tol and --plot a user adds."""
    printed = set()
    commands = ran[0]
    for (_, _, _, output, _), (following, *_) in zip(commands, commands[1:], strict=False):
        printed |= next_steps(output)
        assert tuple(following) in printed or without(following, "--tol", "--plot") in printed, (following, printed)


def test_every_file_the_readme_mentions_exists(ran):
    folder = ran[1]
    placeholder = re.compile(r"MODEL|FILE|NAME|TRIAL")   # the commands' metavariables, as in --help
    missing = [name for name in set(FILE_MENTION.findall(README.read_text())) if not placeholder.search(name)
               and not (ROOT / name).exists() and not (folder / name).exists()]
    assert not missing, f"the README mentions files that are not in the project: {sorted(missing)}"
    for target in re.findall(r"\]\(([^)#]+)\)", README.read_text()):
        if "://" not in target:
            assert (ROOT / target).exists(), target


def test_the_install_block_names_only_what_exists():
    (install,) = [body for language, _, body in blocks() if language == "bash"]
    assert "pip install ." in install and ". .venv/bin/activate" in install
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["symilc"] == "symilc.cli:main"


def test_symilc_new_writes_the_model_the_readme_shows(tmp_path, capsys):
    """The README's model is the template of ``symilc new`` without its explanatory comment lines."""
    (shown,) = [body for language, info, body in blocks() if 'title="two_tank.py"' in info]
    assert main(["new", str(tmp_path / "two_tank.py")]) == 0
    written = (tmp_path / "two_tank.py").read_text()

    def code(text):
        return [line for line in text.splitlines() if line.strip() and not line.strip().startswith("#")]

    assert code(written) == code(shown)
    assert main(["new", str(tmp_path / "two_tank.py")]) == 2          # an existing file is never replaced
    assert "exists" in capsys.readouterr().err


def test_the_report_typesets_its_formulas_and_has_every_glyph(ran):
    path = ran[1] / "reports" / "two_tank.pdf"
    text = "\n".join(page.extract_text() for page in pypdf.PdfReader(path).pages)
    assert "\ufffd" not in text                         # no replacement character: every glyph is there
    for ascii_math in ("||", "x_d", "Itilde", "M^k", "rho(t)", "sup rho", "tau2", "0.666666"):
        assert ascii_math not in text, ascii_math
    for typeset in ("‖𝑀𝑘‖2 < 1", "𝑥𝑑", "𝜌(𝑡)", "√"):   # the formulas, as typst sets them
        assert typeset in text, typeset
