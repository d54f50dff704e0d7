"""The analysis pipeline: typed records per analysis, what counts as a failure, and `symilc report`'s exit
status and PDF when an analysis fails or the first trial diverges."""

import numpy as np
import pypdf
import pytest

import symilc
from symilc.cli import main
from symilc.errors import SymilcValueError
from symilc.pipeline import Analysis, attempt, run_analyses

# y = x^2 + 1 never reaches y_d = 0.5: no x_d exists (Assumption 1 fails)
UNREACHABLE = """
import casadi as ca
import symilc

def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="unreachable output")
    x, t = plant.x, plant.t
    plant.set_dynamics(f=-x, B=ca.DM(1.0))
    plant.set_output(g=x**2 + 1)
    return symilc.Problem(plant, reference=0.5 + 0 * t, horizon=1.0, sample_time=0.1, delay_bounds=(0.02, 0.05),
                          delay=0.03, x0=[0.0], gain=GAIN)
"""

# x' = 3 x from x(0) = 1 crosses the state bound 2 at t = ln(2)/3 = 0.23 < T: the first trial diverges
DIVERGING = """
import casadi as ca
import symilc

def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="diverging first trial")
    x, t = plant.x, plant.t
    plant.set_dynamics(f=3 * x, B=ca.DM(1.0))
    plant.set_output(g=x)
    plant.set_state_bound([2.0])
    return symilc.Problem(plant, reference=1 + 0 * t, horizon=1.0, sample_time=0.1, delay_bounds=(0.02, 0.05),
                          delay=0.03, x0=[1.0], gain=0.5)
"""


def model(tmp_path, text, name, **subs):
    for key, value in subs.items():
        text = text.replace(key, value)
    path = tmp_path / f"{name}.py"
    path.write_text(text)
    return path


def text_of(path) -> str:
    return "\n".join(page.extract_text() for page in pypdf.PdfReader(path).pages)


def test_attempt_records_symilc_and_numerical_failures():
    def symilc_error():
        raise SymilcValueError("x", "is bad", "fix it")

    def singular():
        np.linalg.solve(np.zeros((2, 2)), np.ones(2))

    ok = attempt("learning", lambda: 42)
    assert (ok.name, ok.status, ok.reason, ok.result) == ("learning", "ok", "", 42)
    failed = attempt("synthesis", symilc_error)
    assert failed.status == "failed" and failed.result is None and "x: is bad; fix it" in failed.reason
    numeric = attempt("verification", singular)
    assert numeric.status == "failed" and "LinAlgError" in numeric.reason
    judged = attempt("synthesis", lambda: 1, judge=lambda result: "no gain")
    assert (judged.status, judged.reason, judged.result) == ("failed", "no gain", 1)


@pytest.mark.parametrize("error", [ImportError("no module named cvxpy"), KeyError("bug"), TypeError("bug")])
def test_attempt_does_not_hide_bugs_or_broken_installs(error):
    def broken():
        raise error

    with pytest.raises(type(error)):
        attempt("synthesis", broken)


def test_analysis_record_is_typed():
    with pytest.raises(SymilcValueError, match="^status: "):
        Analysis("synthesis", "maybe")
    with pytest.raises(SymilcValueError, match="^name: "):
        Analysis("plotting", "ok")


def test_no_x_d_and_no_gain_fails_the_synthesis_and_skips_the_rest(tmp_path):
    problem = symilc.load_problem(model(tmp_path, UNREACHABLE, "nogain", GAIN="None"))
    analyses = run_analyses(problem, iterations=2)
    assert [(r.name, r.status) for r in analyses.records.values()] == [
        ("synthesis", "failed"), ("verification", "skipped"), ("learning", "skipped")]
    assert "desired_state" in analyses["synthesis"].reason
    assert analyses["learning"].reason.startswith("there is no gain (the synthesis failed: ")
    assert not analyses.success and analyses.message.startswith("synthesis failed: ")
    assert analyses.gain is None


def test_report_on_a_model_without_x_d_exits_1_and_names_the_failed_analysis(tmp_path, capsys):
    path = model(tmp_path, UNREACHABLE, "nox", GAIN="0.5")
    target = tmp_path / "nox.pdf"
    assert main(["report", str(path), "-o", str(target), "--skip", "learning"]) == 1
    assert "verification failed: there is no desired trajectory x_d" in capsys.readouterr().err
    text = " ".join(text_of(target).split())
    assert "Verification: failed (there is no desired trajectory x_d" in text   # a reason is shown as written
    assert "The verification failed: there is no desired trajectory x_d" in text
    assert "Learning: not run (skipped on request)." in text


def test_report_on_a_diverging_first_trial_says_so(tmp_path, capsys):
    """Every run failed: the report says so on its first page, exits 1 and points to verify."""
    path = model(tmp_path, DIVERGING, "diverging")
    target = tmp_path / "diverging.pdf"
    assert main(["report", str(path), "-o", str(target), "--skip", "verification", "--iterations", "3"]) == 1
    out, err = capsys.readouterr()
    assert "learning failed: every one of the 6 runs failed" in err
    assert f"next: symilc verify {path}" in out
    first_page = " ".join(pypdf.PdfReader(target).pages[0].extract_text().split())
    assert "Learning: failed (every one of the 6 runs failed (the first: diverged at iteration 1" in first_page
    text = " ".join(text_of(target).split())
    assert "crossed the state bound 2" in text
    assert "No trial of the 6 learning runs completed" in text
    assert "6 of 6 learning runs failed, after 0 iterations" in text


def test_a_law_object_is_analysed_as_it_is_and_checked_first():
    """run_analyses with a law object: its own gain (none for a law without L, so no synthesis), and no gain, Q or
    law options beside it; a law built for another problem or an unknown name is refused before any numerics."""
    problem = symilc.load_problem("discrete_delay")
    law = symilc.NormOptimalLaw(problem, R=0.05, initial_state=False)
    for kwargs, field in (({"gain": 0.5}, "gain"), ({"q_filter": 5.0}, "q_filter"),
                          ({"law_options": {"lead": 2}}, "law_options")):
        with pytest.raises(SymilcValueError, match=f"^{field}: is given together with a law object"):
            run_analyses(problem, law=law, **kwargs)
    with pytest.raises(SymilcValueError, match="^law: was built for another problem"):
        run_analyses(symilc.load_problem("linear_delay"), law=law)
    with pytest.raises(SymilcValueError, match="^law: 'noilc' is unknown"):
        run_analyses(problem, law="noilc")
    analyses = run_analyses(problem, law=law, iterations=5, skip=("learning",))
    assert analyses.law is law and analyses.gain is None and analyses.gain_source == ""
    assert analyses["synthesis"].status == "skipped" and analyses["verification"].status == "ok"
    assert analyses.result("verification").converges is True
