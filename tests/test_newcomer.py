"""A newcomer's first hour, played by the tool's own hints: from an empty folder, `symilc new`, then every
command the last `next:` line prints, with default options, until a run converged and a report is written."""

from __future__ import annotations

import contextlib
import io
import shlex

from symilc.cli import main


def run(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        status = main(argv)
    return status, out.getvalue()


def next_command(output: str) -> list[str] | None:
    """The command of the last "next: COMMAND   # why" line, or None."""
    lines = [line for line in output.splitlines() if line.startswith("next: ")]
    return shlex.split(lines[-1][len("next: "):].split("   #")[0]) if lines else None


def test_following_only_the_hints_ends_with_a_converged_run_and_a_report(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert list(tmp_path.iterdir()) == []
    argv = ["symilc", "new", "two_tank.py"]
    steps = []
    for _ in range(12):   # a bounded walk: the chain must end by itself
        status, output = run(argv[1:])
        steps.append((argv[1], status))
        following = next_command(output)
        if following is None:
            break
        assert following[0] == "symilc", following
        argv = following
    commands = [command for command, _ in steps]
    assert commands[0] == "new" and commands[-1] == "report", steps
    assert steps[-1][1] == 0 and (tmp_path / "reports" / "two_tank.pdf").read_bytes()[:5] == b"%PDF-"
    assert ("learn", 0) in steps, steps                       # a run met its tolerance
    assert ("verify", 0) in steps, steps                      # with a certified law
    assert "synthesize" in commands                           # the gain came from the hint, not by hand
    assert (tmp_path / "gain.json").is_file()
