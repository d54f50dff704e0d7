"""One verdict everywhere: verify, its JSON, the report's results, the command learn's hint names, a one-row study
and compare_laws give the same decision and rate; and the matrix-free path decides an n > m plant as the dense
path does, at any N, at the rate of its x0 block's eigenvalues in closed form, which the real loop measures
(tests/nm_plant.py)."""

import json
import pathlib
import re

import nm_plant
import numpy as np
import pytest

import symilc
from symilc.cli import main
from symilc.comparison import compare_laws
from symilc.condition import least_squares_gain
from symilc.report import _verdict_results

TESTS = pathlib.Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def nm_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("nm") / "nm_plant_model.py"
    path.write_text(f"import sys\nsys.path.insert(0, {str(TESTS)!r})\nfrom nm_plant import problem  # noqa: E402,F401\n")
    return path


def test_n_greater_m_decides_the_same_at_every_N_at_the_loops_rate():
    """N = 200 forms M; N = 500, 2 000 and 20 000 are matrix-free (more than Budget.operator_size coordinates). At
    every N verify says "fixed-point family" at the rate of the x0 block's second eigenvalue, from the closed form, to
    1e-6, and the real nonlinear loop, driven for 200 iterations by the confirmation (the neutral direction projected
    away), measures that rate within 2 %: the plant's u block contracts in the 2-norm faster than that rate from a k
    independent of N (tests/nm_plant.py), so no transient of the u block outlasts the 200 trials at any N. One
    delay, so one map per N; verify at N = 20 000 takes most of the time."""
    expected = nm_plant.x0_eigenvalues()
    assert expected[0] == pytest.approx(1.0) and expected[1] > expected[2]   # the neutral mode, then the rate
    rates = []
    for N, method in ((200, "dense"), (500, "operator"), (2000, "operator"), (20000, "operator")):
        p = nm_plant.problem(N)
        v = symilc.verify(p, law=nm_plant.law(p), delays=[p.delay], confirm=200, start=0, progress=False)
        (m,) = v.results["sampled_maps"].values()
        assert m.method == method and v.converges is True and v.exit_code == 0, v.verdict
        assert m.verdict.decision is symilc.Decision.FIXED_POINT_FAMILY and m.neutral.geometric == 1
        assert m.verdict.rate == pytest.approx(expected[1], abs=1e-6), (N, m.verdict.evidence)
        assert m.verdict.facts.neutral.rest.trusted, (N, m.verdict.evidence)   # the u block proved below it
        assert v.verdict.startswith("converges to a fixed point that depends on x_1(0)")
        row = v["confirmation rate"]
        assert row.status == "pass" and row.value == pytest.approx(m.verdict.rate, rel=0.02), (N, row.evidence)
        rates.append(row.value)
    assert max(rates) / min(rates) < 1.02


def _cases(nm_model, tmp_path):
    """(name, problem, gain or None, q_filter, model argument for the CLI, CLI gain flags)."""
    stable = symilc.load_problem("stable_variant")
    L = least_squares_gain(stable)
    gain_file = tmp_path / "ls_gain.json"
    symilc.as_gain(L, stable).save(gain_file, stable)
    return [("n > m", nm_plant.problem(200), None, 20.0, str(nm_model), []),
            ("shipped linear_delay", symilc.load_problem("linear_delay"), None, 20.0, "linear_delay", []),
            ("diverging stable_variant", stable, symilc.as_gain(L, stable), None, "stable_variant",
             ["--gain", str(gain_file)])]


def test_every_consumer_reads_the_same_verdict(nm_model, tmp_path, capsys):
    seen = set()
    for name, p, gain, q, model, gain_flags in _cases(nm_model, tmp_path):
        tau = p.delay
        law = symilc.make_law("paper", p, gain, **({} if q is None else {"q_filter": q}))
        v = symilc.verify(p, gain, law=law, delays=[tau], confirm=0, progress=False)
        nominal = tuple(float(x) for x in p.plant.nominal_params)
        m = v.results["sampled_maps"][(tau, nominal)]
        decision, rate = m.verdict.decision.value, m.verdict.rate
        seen.add(decision)
        # verify's rows, scenarios and JSON
        row = next(c for c in v.rows("sampled") if tuple(c.params or ()) == nominal)
        assert row.status == m.verdict.status and row.value == rate, name
        scenario = next(s for s in v.to_dict()["scenarios"] if tuple(s["parameters"]) == nominal)
        assert (scenario["decision"], scenario["radius"]) == (decision, rate) == (
            scenario["verdict"]["decision"], scenario["verdict"]["rate"]), name
        # the report's figure and results.json read the map of the verdict's worst scenario (the nominal one when
        # the plant has no parameters)
        worst = v.results["sampled_maps"][(tau, tuple(v.coverage.worst[1]))].verdict
        spectral = _verdict_results(v)
        assert spectral["spectral"] == ([tau], [worst.rate]) and spectral["decisions"] == [worst.decision.value], name
        assert worst.rate == v.coverage.worst[2] >= rate, name
        # learn's hint names a verify command; that command says the same
        code, out = main(["learn", model, "--iterations", "2", "-q", *gain_flags,
                          *([] if q is None else ["--q-filter", f"{q:g}"])]), capsys.readouterr().out
        assert code == 1, out   # two trials miss --tol: the hint is printed
        command = re.search(r"`symilc verify ([^`]*)`", out).group(1).split()
        assert main(["verify", *command, "--json", "--confirm", "0"]) in (0, 1)
        cli = json.loads(capsys.readouterr().out)
        match = next(s for s in cli["scenarios"] if tuple(s["parameters"]) == nominal)
        assert match["decision"] == decision and match["radius"] == pytest.approx(rate, rel=1e-9), name
        # a one-row study at the nominal parameters and this delay
        dists = {q_.name: q_.nominal for q_ in p.plant.parameters}
        study = symilc.study(p, gain, samples=1, distributions=dists, delays=tau, q_filter=q, scheduler="serial",
                             progress=False)
        assert study.columns["radius"][0] == pytest.approx(rate, rel=1e-9), name
        assert bool(study.columns["converged"][0]) == m.verdict.converges, name
    assert seen == {"fixed-point family", "converges", "diverges"}


def test_compare_laws_reads_the_map_verdicts():
    """compare_laws certifies each law by its sampled maps at tau1, mid, tau2: the paper's law with Q there has
    verify's decisions and rates at those delays (the n > m plant on a short horizon, N = 40: a fixed-point family;
    the model-based laws it also runs cost O(N^3) dense solves at small N)."""
    p = nm_plant.problem(40)
    laws = compare_laws(p, q_filter=20.0, iterations=2, model_iterations=1)
    j = laws.names.index("paper with Q (20 rad/s)")
    v = symilc.verify(p, law=nm_plant.law(p), delays=laws.delays, confirm=0, progress=False)
    assert [mv.decision.value for mv in laws.verdicts[j]] == [s.decision for s in v.scenarios]
    assert laws.radius[j] == pytest.approx(max(s.radius for s in v.scenarios), rel=1e-9)
    assert laws.to_dict()["decisions"][j] == ["fixed-point family"] * 3
    assert np.isfinite(laws.radius[j])
