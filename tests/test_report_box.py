"""Every output says what verify's verdict says over the whole declared box: the report's rate-over-delay figure,
its learning runs and findings, the laws side by side, and learn's header and hint (uncertain_gain: b in
[0.5, 2.5], nominal 1; with Q at 20 rad/s its sampled map converges at b = 1 and diverges at the vertex b = 2.5)."""

import json
import re

import numpy as np
import pypdf
import pytest

import symilc
from symilc import pipeline, report
from symilc.cli import main
from symilc.comparison import compare_laws
from symilc.learning import learn_sweep

Q = 20.0


@pytest.fixture(scope="module")
def problem():
    return symilc.load_problem("uncertain_gain")   # N = 20


@pytest.fixture(scope="module")
def verdict(problem):
    """verify at tau1, mid, tau2 (given: no refinement) over the nominal point and both vertices."""
    return symilc.verify(problem, q_filter=Q, delays=[0.02, 0.04, 0.06], confirm=0, start=0, progress=False)


def test_the_curve_the_report_draws_is_the_worst_points_and_its_largest_is_the_verdicts_rate(problem, verdict):
    tau, params, rate = verdict.coverage.worst
    assert (tau, params) == (0.02, [2.5]) and rate > 1 and verdict.converges is False
    worst, nominal = verdict.results["delay_curves"]
    assert worst.role == "worst" and worst.params == (2.5,) and worst.where == "b = 2.5"
    assert worst.largest == (tau, rate)
    assert nominal.role == "nominal" and nominal.params == (1.0,) and max(nominal.rates) < 1
    # independent of the map: the simulated loop at that scenario grows at about that rate per trial
    run = symilc.learn(problem, symilc.make_law("paper", problem, problem.gain, q_filter=Q), iterations=40,
                       delay=tau, params=params, disturbances=False, progress=False)
    assert not run.success and run.metadata["params"] == {"b": 2.5}
    growth = symilc.rates.contraction_rate(run.error_change).rate
    assert growth == pytest.approx(rate, rel=0.1)


def test_a_flat_curves_largest_is_the_first_delay_within_the_tie_as_the_verdict_names_it():
    """two_tank's worst curve with Q: the rate does not depend on the delay (0.7075306 at every one) and its digits
    past the seventh differ by how each radius was computed; the verdict names the first delay (tau1), so must the
    curve, not the delay whose rounding came out highest."""
    from symilc.verification import TIE, DelayCurve

    rates = (0.7075306278793775, 0.7075306315859835, 0.7075306316960294, 0.7075306278793775)
    assert max(rates) - min(rates) < TIE * max(rates)
    curve = DelayCurve("worst", (0.6,), "c = 0.6", (0.3, 0.325, 0.475, 0.6), rates, ("converges",) * 4)
    assert curve.largest == (0.3, rates[0])
    apart = DelayCurve("worst", (), "", (0.3, 0.45, 0.6), (0.70, 0.75, 0.70), ("converges",) * 3)
    assert apart.largest == (0.45, 0.75)


def test_the_verdicts_own_figure_draws_the_reports_curves(verdict):
    """Verdict.plot's rate-over-delay panel is the report's figure: the worst point's curve (its largest the
    verdict's rate, 1.397 at b = 2.5) and the nominal one, labelled alike, not one line per row of the table."""
    fig = verdict.plot()
    lines = [line for line in fig.axes[1].get_lines() if line.get_label() != "1"]
    assert [line.get_label() for line in lines] == ["worst point: b = 2.5", "nominal: b = 1"]
    worst = lines[0]
    assert max(worst.get_ydata()) == verdict.coverage.worst[2]
    assert list(worst.get_xdata()) == [0.02, 0.04, 0.06]


def test_the_learning_runs_add_the_verdicts_worst_scenario(problem, verdict):
    delays, params = pipeline.learning_scenarios(problem, verdict)
    assert delays == [0.02, 0.04, 0.06, 0.02]
    assert params.tolist() == [[1.0], [1.0], [1.0], [2.5]]
    assert pipeline.learning_scenarios(problem, None)[0] == [0.02, 0.04, 0.06]   # no verdict: nominal only


def text_of(path) -> str:
    return " ".join(" ".join(page.extract_text() for page in pypdf.PdfReader(path).pages).split())


@pytest.fixture(scope="module")
def laws(problem):
    return compare_laws(problem, q_filter=Q, iterations=2, model_iterations=1,
                        scenarios=[(0.02, [2.5])])


def test_the_laws_side_by_side_certify_the_verified_law_where_verify_does(problem, laws, verdict):
    j = laws.names.index(f"paper with Q ({Q:g} rad/s)")
    assert laws.radius[j] == pytest.approx(verdict.coverage.worst[2], rel=1e-9)   # was the nominal 0.72
    assert laws.worst[j] == (0.02, [2.5])
    assert {(tau, tuple(pt)) for tau, pt in laws.scenarios} == {(tau, (b,)) for tau in (0.02, 0.04, 0.06)
                                                                for b in (0.5, 1.0, 2.5)}
    assert laws.to_dict()["worst"][j] == {"delay": 0.02, "parameters": [2.5]}
    with pytest.raises(symilc.SymilcValueError, match="scenarios"):
        compare_laws(problem, scenarios=[(0.02, [1.0, 2.0])])


@pytest.fixture(scope="module")
def written(problem, verdict, laws, tmp_path_factory):
    law = symilc.make_law("paper", problem, problem.gain, q_filter=Q)
    delays, params = pipeline.learning_scenarios(problem, verdict)
    runs = learn_sweep(problem, law, iterations=40, delays=delays, params=params, disturbances=False, progress=False)
    path = tmp_path_factory.mktemp("box") / "ug.pdf"
    symilc.write_report(problem, path, verdict=verdict, learning=runs, law=law, laws=laws)
    return path, runs


def test_the_report_shows_the_worst_point_and_never_explains_a_diverging_map_away(written, verdict):
    path, runs = written
    text = text_of(path)
    rate = verdict.coverage.worst[2]
    caption = re.search(r"Figure 2:(.*?)Figure 3", text).group(1)
    assert f"largest {report.format_value(rate)} at 𝜏 = 0.02, 𝑏 = 2.5" in caption
    assert "worst scenario" in caption and "nominal point" in caption
    assert "0.7237" not in caption                                       # the nominal curve's top is not "largest"
    assert [r.metadata["params"] for r in runs.runs][-1] == {"b": 2.5} and not runs.runs[-1].success
    assert "(𝜏 = 0.02, b = 2.5, without 𝑤,𝑣) failed" in text          # every run says where it ran
    findings = text.split("Findings")[-1].split("•")
    for item in findings:   # a sampled map shown to diverge is a necessary condition failing, never "sufficient"
        if "sufficient conditions" in item:
            assert "sampled map" not in item, item
    assert any("necessary condition" in item and "sampled map, 𝜏 = 0.02, 𝑏 = 2.5" in item for item in findings)
    data = json.loads(pypdf.PdfReader(path).attachments["results.json"][0])
    assert data["spectral"]["curves"][0]["parameters"] == [2.5]
    assert max(data["spectral"]["radius"]) == pytest.approx(rate, rel=1e-12)
    assert "paper with Q (20 rad/s) 1.397 at 𝜏 = 0.02, b = 2.5" in text


def test_learn_says_where_it_ran_and_its_hint_does_not_pass_for_verification(capsys):
    assert main(["learn", "uncertain_gain", "--q-filter", "20", "--iterations", "10"]) == 0
    out = capsys.readouterr().out
    header = out.splitlines()[0]
    assert "true tau = 0.04, b = 1 (nominal; one point of the declared box b in [0.5, 2.5]" in header
    (hint,) = [line for line in out.splitlines() if line.startswith("next: ")]
    assert "this run was one point, tau = 0.04, b = 1" in hint and "covers the box b in [0.5, 2.5]" in hint
    assert main(["learn", "uncertain_gain", "--q-filter", "20", "--iterations", "40", "--param", "b=2.5"]) == 1
    out = capsys.readouterr().out
    assert "b = 2.5 (set by --param" in out and "diverged" in out and "next: symilc verify" in out


@pytest.mark.parametrize("item, field", [("c=1", "no parameter"), ("b=9", "outside its bounds"),
                                         ("b=x", "not a number"), ("b", "no NAME=")])
def test_a_bad_param_is_one_line_and_exit_2(item, field, capsys):
    assert main(["learn", "uncertain_gain", "--param", item]) == 2
    err = capsys.readouterr().err.strip()
    assert "--param" in err and field in err and len(err.splitlines()) == 1


def test_learn_records_the_parameters_of_every_run(problem):
    sweep = learn_sweep(problem, iterations=2, delays=[0.02, 0.06], params=[[0.5], [2.0]], progress=False)
    assert [r.metadata["params"] for r in sweep.runs] == [{"b": 0.5}, {"b": 2.0}]
    assert symilc.learn(problem, iterations=2, progress=False).metadata["params"] == {"b": 1.0}
    assert np.array_equal(problem.plant.nominal_params, [1.0])
