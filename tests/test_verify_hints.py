"""The next step verify names after a law that does not converge: a lower Q cutoff only where the frozen-time row
fails (where it passes with the law's own Q, the divergence lies elsewhere and a lower cutoff can make it worse), and a
synthesized gain where the model's own gain misses (7)."""

from __future__ import annotations

import shlex

import numpy as np

from symilc import hints
from symilc.cli import main
from symilc.condition import FrozenTimeFactor
from symilc.verification import Check, Verdict


def _frozen() -> FrozenTimeFactor:
    """r(w) = 0.5 below 10 rad/s and 3 above: a low-pass Q with its cutoff well below 10 rad/s cures it."""
    omegas = np.linspace(0.0, 100.0, 2001)
    r = np.where(omegas < 10.0, 0.5, 3.0)
    return FrozenTimeFactor(omegas, r, 10.0, 3.0, 10.0, (0.05, 0.4))


def _verdict(frozen_status: str, condition: float) -> Verdict:
    checks = [Check("frozen-time sup |Q| r(w)", 0.9 if frozen_status == "pass" else 1.4, "< 1", frozen_status, "",
                    kind="frozen"),
              Check("(7) sup rho(t)", condition, "< 1", "pass" if condition < 1 else "fail", "", kind="(7)"),
              Check("sampled map, tau = 0.05", 2.99, "spectral radius < 1", "fail", "", kind="sampled", delay=0.05)]
    return Verdict("edge", checks, "does not converge", False, results={"frozen": _frozen()})


def test_a_lower_cutoff_is_named_only_where_the_frozen_time_row_fails():
    cured = hints.after_verify("edge.py", _verdict("fail", 0.2), {"--q-filter": 10.0})
    assert cured is not None and "--q-filter" in cured.command
    assert float(shlex.split(cured.command)[-1]) < 10.0
    assert hints.after_verify("edge.py", _verdict("pass", 0.2), {"--q-filter": 10.0}) is None


def test_a_model_gain_that_misses_7_gets_a_synthesized_one():
    hint = hints.after_verify("edge.py", _verdict("pass", 1.5), {"--q-filter": 10.0})
    assert hint is not None and hint.command == "symilc synthesize edge.py -o gain.json"
    assert "sup rho = 1.5" in hint.reason
    given = hints.after_verify("edge.py", _verdict("pass", 1.5), {"--gain": "mine.json", "--q-filter": 10.0})
    assert given is None   # the user's own gain: synthesize would not be theirs


def test_verify_of_the_uncertain_gain_with_its_model_gain_names_synthesize(tmp_path, monkeypatch, capsys):
    """The shipped uncertain_gain with a Q-filter diverges at b = 2.5 and (7) fails there: the hint is synthesize, which
    runs as printed."""
    monkeypatch.chdir(tmp_path)
    assert main(["verify", "uncertain_gain", "--q-filter", "20", "--confirm", "0", "--start", "0"]) == 1
    out = capsys.readouterr().out
    (line,) = [line for line in out.splitlines() if line.startswith("next: ")]
    assert line.startswith("next: symilc synthesize uncertain_gain -o gain.json   # (7) fails")
    assert main(shlex.split(line[len("next: "):].split("   #")[0])[1:]) == 0 and (tmp_path / "gain.json").is_file()
