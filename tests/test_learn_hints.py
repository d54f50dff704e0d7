"""What learn says of a run that missed --tol: one reading of its sup|e_k| (``learning.error_trend``) behind both the
run's message and the next-step hint, so that a floor is told from growth after a transient, and the tolerance the
hint proposes is met when its command runs as printed."""

from __future__ import annotations

import json
import shlex

import numpy as np
import pytest

from symilc.cli import main
from symilc.learning import RISEN, error_trend


def _next(output: str) -> list[str]:
    (line,) = [line for line in output.splitlines() if line.startswith("next: ")]
    return shlex.split(line[len("next: "):].split("   #")[0])[1:]


def test_a_geometric_fall_is_falling():
    trend = error_trend(0.8 ** np.arange(40))
    assert trend.kind == "falling" and trend.best_iteration == 40


def test_a_noisy_floor_is_settled_and_its_floor_bounds_the_last_quarter():
    k = np.arange(1, 201)
    sup = np.maximum(0.5 ** k, 1e-3 * (1 + 0.3 * np.random.default_rng(0).random(200)))
    trend = error_trend(sup)
    assert trend.kind == "settled"
    assert trend.floor == sup[150:].max() and trend.last == sup[-1]
    assert trend.floor < RISEN * trend.best   # scattered about the floor: no rise


@pytest.mark.parametrize("sup, best_iteration", [
    (np.concatenate([0.8 ** np.arange(8) * 1e-3 / 0.8 ** 7, np.linspace(1e-3, 5e-3, 30)]), 8),   # fell, then grew
    (np.linspace(0.5, 3.0, 40), 1),                                                            # grew from the start
    (np.array([0.4, 0.2, 0.5]), 2),                                                            # short, ends above start
])
def test_growth_is_rising_and_says_how(sup, best_iteration):
    trend = error_trend(sup)
    assert trend.kind == "rising" and trend.best_iteration == best_iteration
    assert f"{sup[-1]:.3g}" in trend.growth() and f"{sup.min():.3g}" in trend.growth()


def test_a_short_run_past_its_best_is_unclear_and_the_hint_does_not_call_it_falling(tmp_path, monkeypatch, capsys):
    """Three iterations that fell and rose a little (below the start): neither a floor nor growth can be read from
    them, and the hint asks for more iterations without saying the error still falls."""
    trend = error_trend([1.32, 1.11, 1.15])
    assert trend.kind == "unclear" and trend.best_iteration == 2
    assert error_trend([1.32, 1.11, 1.05]).kind == "falling"   # short, and at its smallest at the end
    monkeypatch.chdir(tmp_path)
    assert main(["learn", "stable_variant", "--iterations", "3", "--json"]) == 1   # diverges, slowly at first
    sup = json.loads(capsys.readouterr().out)["error_sup"]
    assert sup[-1] < sup[0] and sup[-1] > min(sup)   # what the run did: below its start, above its best
    assert main(["learn", "stable_variant", "--iterations", "3"]) == 1
    out = capsys.readouterr().out
    assert "still falling" not in out and "too few iterations to tell" in out
    assert _next(out) == ["learn", "stable_variant", "--iterations", "6"]


def test_a_value_not_finite_is_diverged():
    assert error_trend([0.5, 0.7, np.inf]).kind == "diverged"
    assert error_trend([0.5, np.nan, 1.0]).kind == "diverged"


def test_an_error_that_grows_after_a_transient_sends_the_user_to_verify(tmp_path, monkeypatch, capsys):
    """uncertain_gain without a Q-filter: sup|e| falls for a few trials, then grows. learn must not call that a
    floor and propose a looser --tol (the looser run would fail again)."""
    monkeypatch.chdir(tmp_path)
    code = main(["learn", "uncertain_gain", "--iterations", "20"])
    out = capsys.readouterr().out
    assert code == 1
    assert "and then grew to" in out and "settled" not in out
    assert _next(out) == ["verify", "uncertain_gain"]


def test_a_settled_error_gets_a_tolerance_that_its_rerun_meets(tmp_path, monkeypatch, capsys):
    """uncertain_gain with a Q-filter settles on the filter's floor, above --tol 1e-7: the hint's --tol is met by the
    same run, as printed (exit 0)."""
    monkeypatch.chdir(tmp_path)
    code = main(["learn", "uncertain_gain", "--q-filter", "20", "--tol", "1e-7", "--iterations", "60"])
    out = capsys.readouterr().out
    assert code == 1 and "the error settled near" in out
    rerun = _next(out)
    assert rerun[:2] == ["learn", "uncertain_gain"] and "--tol" in rerun
    assert main(rerun) == 0
    assert "met the tolerance" in capsys.readouterr().out
