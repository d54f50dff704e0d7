"""Conventions across commands: python -m symilc, "did you mean", no option prefixes, symilc models, one
behaviour for a missing gain, the same iteration default everywhere, created output folders, bad references."""

from __future__ import annotations

import argparse
import inspect
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import symilc
import symilc.shipped
from symilc.cli import build_parser, main
from symilc.learning import learn, learn_sweep
from symilc.pipeline import run_analyses
from symilc.report import report_model
from symilc.reproduce import reproduce_seed
from symilc.studies import study

ROOT = Path(__file__).resolve().parents[1]


def cli(argv, capsys) -> tuple[int, str, str]:
    try:
        status = main([str(a) for a in argv])
    except SystemExit as exc:   # argparse's usage errors
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


def test_python_dash_m_symilc_is_the_command():
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-m", "symilc", "models"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert all(name in done.stdout for name in symilc.shipped.names())


@pytest.mark.parametrize(("argv", "suggestion"), [
    (["verfy", "x"], "did you mean 'verify'?"),
    (["learn", "linear_delay", "--iteration", "5"], "did you mean --iterations?"),
    (["learn", "linear_delay", "--law", "papr"], "did you mean 'paper'?"),
    (["verify", "lineardelay"], "did you mean 'linear_delay'?"),
])
def test_a_typo_gets_one_line_with_a_did_you_mean(argv, suggestion, capsys):
    status, _, err = cli(argv, capsys)
    assert status == 2 and suggestion in err and len(err.strip().splitlines()) == 1, err


def test_an_option_prefix_is_not_the_option(capsys):
    status, _, err = cli(["learn", "linear_delay", "--iteration", "5"], capsys)
    assert status == 2 and "unrecognized arguments: --iteration 5" in err and "see symilc learn --help" in err


def test_the_iteration_default_is_one_number_everywhere():
    defaults = {f.__name__: inspect.signature(f).parameters["iterations"].default
                for f in (learn, learn_sweep, run_analyses, report_model, reproduce_seed, study)}
    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name in ("learn", "report", "reproduce", "study"):
        (action,) = [a for a in commands[name]._actions if "--iterations" in a.option_strings]
        defaults[f"symilc {name}"] = action.default
    assert set(defaults.values()) == {300}, defaults


def test_a_missing_gain_is_said_the_same_way_by_verify_learn_and_report(tmp_path, capsys):
    model = tmp_path / "two_tank.py"
    assert cli(["new", model], capsys)[0] == 0
    lines = {}
    for argv, expected in ((["verify", model], 1), (["learn", model], 2), (["report", model], 2)):
        status, out, err = cli(argv, capsys)
        assert status == expected, (argv, out, err)
        (lines[argv[0]],) = [line for line in out.splitlines() if line.startswith("next: ")]
    assert len(set(lines.values())) == 1, lines
    line = lines["verify"]
    assert line.startswith(f"next: symilc synthesize {model} -o gain.json") and "L = [[0.5, 0.0], [0.0, 0.5]]" in line
    assert not (tmp_path / "reports").exists() or not any((tmp_path / "reports").iterdir())


def test_a_missing_output_folder_is_created_and_the_file_announced(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    target = tmp_path / "new" / "sub" / "gain.json"
    status, out, _ = cli(["synthesize", "linear_delay", "-o", target], capsys)
    assert status == 0 and target.is_file() and f"gain written to {target}" in out


NON_FINITE = """
import casadi as ca
import symilc

def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="one over t")
    plant.set_dynamics(f=-plant.x, B=ca.DM(1.0))
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=1 / plant.t, horizon=1.0, sample_time=0.1, delay_bounds=(0.02, 0.05))
"""


def test_a_reference_that_is_not_finite_is_bad_input(tmp_path, capsys):
    path = tmp_path / "inf.py"
    path.write_text(NON_FINITE)
    status, _, err = cli(["verify", path], capsys)
    assert status == 2 and "reference: y_d(t) is not finite at t = 0" in err and len(err.strip().splitlines()) == 1


def test_the_old_models_module_still_works_and_warns():
    sys.modules.pop("symilc.models", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import symilc.models as old
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)
    assert old.names() == symilc.shipped.names() and old.model_file("linear_delay").is_file()


@pytest.mark.parametrize(("bound", "cutoff"), [(3.59, 2.0), (42.9, 30.0), (1.0, 0.5), (0.143, 0.1)])
def test_the_suggested_cutoff_is_a_round_number_with_a_margin_below_the_bound(bound, cutoff):
    from symilc.hints import nice_below

    assert nice_below(bound) == cutoff and nice_below(bound) <= 0.7 * bound


@pytest.mark.parametrize(("floor", "tol"), [(0.00227, 0.005), (0.0004, 0.001), (0.09, 0.2)])
def test_the_suggested_tolerance_is_a_round_number_with_a_margin_above_the_floor(floor, tol):
    from symilc.hints import nice_above

    assert nice_above(floor) == tol and nice_above(floor) >= 1.5 * floor


def test_rerun_replaces_or_adds_one_option():
    from symilc.hints import rerun

    assert rerun(["learn", "m.py", "--tol", "1e-3"], "--tol", 0.005) == "symilc learn m.py --tol 0.005"
    assert rerun(["learn", "m.py", "--tol=1e-3"], "--tol", 0.005) == "symilc learn m.py --tol=0.005"
    assert rerun(["learn", "my model.py"], "--iterations", 600) == "symilc learn 'my model.py' --iterations 600"
