"""Exit codes with one meaning per command, --version, help texts, the trial command, --force,
and the result objects' shared interface (short reprs, no truth value, .plot() -> Figure)."""

from __future__ import annotations

import json
import shlex

import matplotlib
import numpy as np
import pytest
from test_cli_fuzz import model_text

import symilc
import symilc.rates
from symilc.cli import build_parser, main

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 1-state model whose paper law converges in a few iterations (spectral radius 0.5)."""
    path = tmp_path_factory.mktemp("cli") / "tiny.py"
    path.write_text(model_text())
    return path


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("symilc 0.")


def test_version_is_the_trees_own_and_the_packagings(capsys, monkeypatch):
    """--version reads symilc/version.py (not the metadata of whatever distribution is installed), and the packaging
    takes its version from there too: one source."""
    import tomllib
    from pathlib import Path

    import symilc.version

    monkeypatch.setattr(symilc.version, "VERSION", "9.8.7")
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == "symilc 9.8.7"
    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "symilc.version.VERSION"}


@pytest.mark.parametrize("command", ["verify", "synthesize", "learn", "trial", "report", "reproduce"])
def test_every_help_states_the_exit_codes(command):
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices[command]
    text = sub.format_help()
    assert "exit status:" in text and "  0  " in text and "  2  bad input" in text and "--quiet" in text


def test_synthesize_exits_1_and_writes_nothing_when_no_gain_meets_7(tmp_path, capsys):
    model = tmp_path / "flip.py"     # B = a with a in [-1, 1.2]: the sign of B is unknown, no constant L helps
    model.write_text(model_text(B="a", bounds="(-1.0, 1.2)"))
    code, out, _ = run(["synthesize", model, "-o", tmp_path / "g.json"], capsys)
    assert code == 1 and "no gain of structure constant meets condition (7)" in out and "nothing written" in out
    assert not (tmp_path / "g.json").exists()
    code, out, _ = run(["synthesize", model, "--json"], capsys)
    data = json.loads(out)
    assert code == 1 and data["meets"] is False and data["rho"] >= 1 - 1e-9


def test_synthesize_exits_0_and_records_the_fingerprint(tiny, tmp_path, capsys):
    code, out, _ = run(["synthesize", tiny, "-o", tmp_path / "g.json"], capsys)
    assert code == 0 and "gain written to" in out
    stored = json.loads((tmp_path / "g.json").read_text())
    assert stored["fingerprint"] == symilc.gain.fingerprint(symilc.load_problem(tiny))


def test_learn_exit_code_is_the_tolerance(tiny, capsys):
    code, out, _ = run(["learn", tiny, "--iterations", "40", "-q"], capsys)
    assert code == 0 and "met the tolerance: sup|e_K| <= tol = 0.001" in out
    code, out, _ = run(["learn", tiny, "--iterations", "40", "-q", "--tol", "1e-30"], capsys)
    assert code == 1 and "NOT met" in out      # the same run, a tolerance it cannot reach (round-off is 1e-16)


def test_learn_hints_from_what_the_run_measured_and_names_the_verify_command(tiny, capsys):
    """A run that misses --tol reads its own rate (no sampled map is built inside learn) and prints the verify
    command that decides; on this scalar plant the law contracts by 0.5 per iteration (its sampled map's radius)."""
    code, out, _ = run(["learn", tiny, "--iterations", "2", "-q"], capsys)
    assert code == 1 and "NOT met" in out
    assert "too few iterations to measure a rate" in out and f"`symilc verify {tiny} --delays " in out
    code, out, _ = run(["learn", tiny, "--iterations", "12", "-q", "--tol", "1e-9"], capsys)
    same = symilc.learn(symilc.load_problem(tiny), iterations=12, tol=1e-9, progress=False)
    measured = symilc.rates.contraction_rate(same.error_change)
    assert code == 1 and f"the run measured a rate of {measured.describe()}" in out, out
    assert measured.rate < 0.5 and f"--delays {same.delay:g}`" in out


def test_learn_plot_draws_three_panels(tiny, tmp_path, capsys):
    path = tmp_path / "run.png"
    code, _, _ = run(["learn", tiny, "--iterations", "8", "-q", "--plot", path], capsys)
    assert code == 0 and path.stat().st_size > 0
    problem = symilc.load_problem(tiny)
    fig = symilc.learn(problem, iterations=3, progress=False).plot()
    labels = [a.get_ylabel() for a in fig.axes]
    assert len(fig.axes) == 3 and labels[1].startswith("$y_k") and labels[2] == "$u_k(t)$"


def test_force_uses_a_gain_of_another_model_and_says_what_differs(tiny, tmp_path, capsys):
    other = tmp_path / "other.py"
    other.write_text(model_text(name='"other"', f="-2*a*x + 0.1*x_tau"))
    gain = tmp_path / "other.json"
    symilc.Gain.constant([[0.5]], 1.0).save(gain, symilc.load_problem(other))
    code, _, err = run(["learn", tiny, "--gain", gain, "--iterations", "3", "-q"], capsys)
    assert code == 2 and "was made for 'other'" in err and "plant (f, B, w, g, v, history or parameters) differs" in err
    code, out, err = run(["learn", tiny, "--gain", gain, "--iterations", "40", "-q", "--force"], capsys)
    assert code == 0 and "--force: using" in err and "model name: 'other' (gain) vs 'tiny' (here)" in err


def _then(out: str) -> list[list[str]]:
    """The commands a trial's "then:" names, as a shell reads them."""
    return [shlex.split(part) for part in out.split("then: ", 1)[1].split("`")[1::2]]


def test_trial_writes_the_first_trial_file(tiny, tmp_path, capsys):
    path = tmp_path / "trial_1.csv"
    code, out, _ = run(["trial", tiny, "--q-filter", "3", "-o", path], capsys)
    assert code == 0
    problem = symilc.load_problem(tiny)
    trial = symilc.read_trial(path, problem, need_y=False)
    assert trial.y is None and np.array_equal(trial.t, problem.timepts) and np.array_equal(trial.u, problem.u0)
    assert problem.plant.r == 1 and "fill in y1, then: " in out   # one output: not "y1..y1"
    # the loop the README describes: fill in y, run the command trial printed (the law's options travel along)
    (learn,) = _then(out)
    assert learn == ["symilc", "learn", str(tiny), "--q-filter", "3", "--measured", str(path), "--next",
                     str(tmp_path / "trial_2.csv")]
    text = path.read_text().splitlines()
    filled = text[:2] + [line + "0.1" for line in text[2:]]
    path.write_text("\n".join(filled) + "\n")
    code, out, _ = run(learn[1:], capsys)
    assert code == 0 and (tmp_path / "trial_2.csv").exists()


def test_trial_of_a_model_without_a_gain_names_the_synthesis_first(tmp_path, capsys):
    model = tmp_path / "no_gain.py"
    model.write_text(model_text(gain="None"))
    code, out, _ = run(["trial", model, "-o", tmp_path / "trial_1.npz"], capsys)
    assert code == 0
    synthesize, learn = _then(out)
    assert synthesize == ["symilc", "synthesize", str(model), "-o", "gain.json"]
    assert learn[:5] == ["symilc", "learn", str(model), "--gain", "gain.json"]


def test_results_have_short_reprs_no_truth_value_and_plot_a_figure(tiny):
    from matplotlib.figure import Figure

    problem = symilc.load_problem(tiny)
    design = symilc.synthesize(problem)
    run_ = symilc.learn(problem, iterations=5, progress=False)
    sweep = symilc.learn_sweep(problem, iterations=3, delays=[0.01, 0.02], progress=False)
    sim = symilc.simulate(problem, None)
    verdict = symilc.verify(problem, confirm=0)
    for result in (design, run_, sweep, sim, verdict):
        assert len(repr(result)) < 250, repr(result)
        assert isinstance(result.success, bool) and isinstance(result.message, str)
        with pytest.raises(TypeError, match="use .success"):
            bool(result)
        assert isinstance(result.plot(), Figure)
    assert "rho* = " in repr(design) and "sup|e|" in repr(run_) and "checks" in repr(verdict)
    from symilc.condition import condition, frozen_time_factor
    for analysis in (condition(problem, design.gain), frozen_time_factor(problem, design.gain)):
        assert isinstance(analysis.plot(), Figure)   # the condition's analyses follow the same .plot() contract
    assert verdict.success == (verdict.exit_code == 0) and verdict.message == verdict.verdict


def test_progress_on_stderr_only_when_asked_or_on_a_terminal(tiny, capsys):
    problem = symilc.load_problem(tiny)
    code, out, err = run(["synthesize", tiny], capsys)        # stderr is not a terminal here: no bar
    assert code == 0 and err == "" and "rho* = " in out      # the one-line summary either way
    symilc.synthesize(problem, progress=True)
    symilc.verify(problem, confirm=0, progress=True)
    symilc.learn(problem, iterations=3, progress=True)
    err = capsys.readouterr().err
    assert "synthesize" in err and "verify" in err and "learn" in err
    code, _, err = run(["learn", tiny, "--iterations", "3", "--quiet"], capsys)
    assert err == ""
