"""The law on the command line: every command that runs a law (verify, learn, report, study) takes the same options,
refuses one that does not apply to the law in one line (exit 2), and its next-step hints carry the user's law so that
the printed command runs as printed, with paths that need quoting too."""

from __future__ import annotations

import json
import shlex

import numpy as np
import pypdf
import pytest
from test_cli_fuzz import model_text

from symilc import hints
from symilc.cli import main


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def next_command(output: str) -> list[str]:
    """The words of the last "next: COMMAND   # why" line (as a shell reads them)."""
    (line, *_) = [line for line in reversed(output.splitlines()) if line.startswith("next: ")]
    words = shlex.split(line[len("next: "):].split("   #")[0])
    assert words[0] == "symilc", line
    return words[1:]


def attached_results(pdf) -> dict:
    return json.loads(pypdf.PdfReader(pdf).attachments["results.json"][0])


def test_verify_learn_report_of_a_law_without_l_follow_their_hints(tmp_path, monkeypatch, capsys):
    """verify -> learn -> report of the norm-optimal law on the discrete-time plant, each command the one the previous
    printed: the law's options travel along, and the report (no gain L, no x_d: verified along the law's fixed point
    on the model) converges and exits 0."""
    monkeypatch.chdir(tmp_path)
    law = ["--law", "noilc", "--weights", "1", "0.05", "--fixed-x0"]
    code, out, _ = run(["verify", "discrete_delay", *law, "--confirm", "0", "--start", "0", "-q"], capsys)
    assert code == 0
    learn = next_command(out)
    assert learn == ["learn", "discrete_delay", *law]
    code, out, _ = run([*learn, "--iterations", "20", "-q"], capsys)
    assert code == 0
    report = next_command(out)
    assert report == ["report", "discrete_delay", *law]
    code, out, err = run([*report, "--iterations", "20", "-q"], capsys)
    assert code == 0 and err == "" and "report written to reports/discrete_delay.pdf" in out
    results = attached_results(tmp_path / "reports" / "discrete_delay.pdf")
    assert results["gain"] is None and results["law"]["kind"] == "noilc" and results["law"]["R"] == [0.05]
    assert results["verdict"]["verdict"].startswith("converges locally around the model's own fixed point")
    assert results["analyses"] == {"failed": {}, "skipped": {"synthesis": "the law has no gain L: it learns from "
                                                                          "the model"}}
    text = "".join(page.extract_text() for page in pypdf.PdfReader(tmp_path / "reports" / "discrete_delay.pdf").pages)
    assert "No gain: the norm-optimal law has none" in text and "There was no gain to judge" not in text


def test_learns_hint_report_runs_as_printed(tmp_path, monkeypatch, capsys):
    """The hint `symilc report MODEL --law noilc` that learn prints after a run that met --tol runs as printed."""
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(["learn", "discrete_delay", "--law", "noilc", "--iterations", "10", "-q"], capsys)
    assert code == 0 and out.splitlines()[-1].startswith("next: symilc report discrete_delay --law noilc   # ")
    code, out, err = run([*next_command(out), "-q"], capsys)
    assert code == 0 and err == "" and (tmp_path / "reports" / "discrete_delay.pdf").is_file()


def test_hints_quote_a_model_and_a_gain_path_with_a_space(tmp_path, monkeypatch, capsys):
    """A model file and a gain file whose paths hold a space: the hints quote them (shlex), and the commands they
    print run as printed: learn's report hint, and the verify command of its measured-rate message."""
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / "my models"
    folder.mkdir()
    model = folder / "tiny plant.py"
    model.write_text(model_text())
    gain = folder / "my gain.json"
    assert run(["synthesize", model, "-o", gain], capsys)[0] == 0
    code, out, _ = run(["learn", model, "--gain", gain, "--q-filter", "20", "--iterations", "40", "-q"], capsys)
    assert code == 0
    report = next_command(out)
    assert report == ["report", str(model), "--gain", str(gain), "--q-filter", "20"]
    assert f"'{model}'" in out and f"'{gain}'" in out
    code, out, err = run([*report, "-o", tmp_path / "tiny report.pdf", "-q"], capsys)
    assert code == 0 and err == "" and (tmp_path / "tiny report.pdf").is_file()

    code, out, _ = run(["learn", model, "--gain", gain, "--iterations", "2", "-q"], capsys)
    assert code == 1
    verify = shlex.split(out.split("`")[1])   # "... `symilc verify MODEL --delays TAU --gain GAIN` decides ..."
    assert verify[:3] == ["symilc", "verify", str(model)] and verify[-2:] == ["--gain", str(gain)]
    code, out, err = run([*verify[1:], "--confirm", "0", "--start", "0", "-q"], capsys)
    assert code == 0 and err == ""


def test_law_flags_write_every_kind_of_option_so_that_it_reads_back():
    law = {"--law": "noilc", "--weights": [1.0, 1e-4, 1e-5], "--fixed-x0": True, "--robust": "worst",
           "--q-filter": None, "--inner": 3, "--gain": "my gain.json"}
    words = hints.law_flags(law)
    assert words == ["--law", "noilc", "--weights", "1", "0.0001", "1e-05", "--fixed-x0", "--robust", "worst",
                     "--inner", "3", "--gain", "my gain.json"]
    assert hints.command("symilc", "learn", "m.py", *words).endswith("--gain 'my gain.json'")
    for value in (0.1 + 0.2, 1 / 3, 12.5, 1e-300, 123456789.123):
        assert float(hints.word(value)) == value


@pytest.mark.parametrize(("argv", "field"), [
    (["report", "discrete_delay", "--law", "noilc", "--gain", "g.json"], "--gain"),
    (["report", "discrete_delay", "--law", "newton", "--structure", "constant"], "--structure"),
    (["report", "discrete_delay", "--law", "noilc", "--q-filter", "10"], "--q-filter"),
    (["report", "discrete_delay", "--law", "model-free"], "--step"),
    (["verify", "discrete_delay", "--law", "noilc", "--weights", "1"], "--weights"),
    (["verify", "discrete_delay", "--law", "inverse", "--weights", "1", "2"], "--weights"),
    (["verify", "discrete_delay", "--step", "0.5"], "--step"),
    (["learn", "discrete_delay", "--law", "gradient", "--inner", "3"], "--inner"),
    (["learn", "discrete_delay", "--law", "inverse", "--fixed-x0"], "--fixed-x0"),
    (["learn", "discrete_delay", "--lead", "2"], "--lead"),
    (["learn", "discrete_delay", "--law", "model-free", "--step", "1", "--gamma", "0.5"], "--gamma"),
    (["study", "discrete_delay", "--law", "gradient", "--u-max", "1"], "--u-max"),
])
def test_an_option_that_does_not_apply_to_the_law_is_one_line_and_exit_2(argv, field, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, out, err = run([*argv, "-q"], capsys)
    assert code == 2 and out == "" and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith(f"symilc {argv[0]}: {field}: ") and ("; use it with --law" in err or "; give" in err), err
    assert not (tmp_path / "reports").exists()   # refused before any work


def test_make_demo_reports_the_plants_outside_the_class_with_the_law_verify_certifies():
    """make demo's law for the servo is the one `symilc verify double_mass_servo --law noilc --weights 1 1e-4 1e-5
    --fixed-x0` certifies (tests/test_servo.py), its law for the discrete-time plant verifies as converging, and its
    law for the nonlinear relative-degree-two plant is the one tests/test_plants.py verifies against a run."""
    import symilc
    from symilc.cli import _make_law, build_parser
    from symilc.demo import report_options

    servo = symilc.load_problem("double_mass_servo")
    args = build_parser().parse_args(["verify", "double_mass_servo", "--law", "noilc", "--weights", "1", "1e-4",
                                      "1e-5", "--fixed-x0"])
    assert report_options("double_mass_servo", servo)["law"].describe() == _make_law(args, servo, None).describe()
    plant = symilc.load_problem("discrete_delay")
    law = report_options("discrete_delay", plant)["law"]
    assert symilc.verify(plant, law=law, confirm=0, start=0, progress=False).converges is True
    nonlinear = symilc.load_problem("relative_degree_two")   # the law tests/test_plants.py verifies and runs there
    assert report_options("relative_degree_two", nonlinear)["law"].describe() == symilc.NormOptimalLaw(
        nonlinear, R=1e-11, initial_state=False).describe()


def test_report_of_the_p_type_law_with_a_lead(tmp_path, capsys):
    """--law p --lead K reaches the report's law (built by the analyses with the model's gain), and the PDF says so."""
    model = tmp_path / "tiny.py"
    model.write_text(model_text())
    pdf = tmp_path / "p.pdf"
    code, out, err = run(["report", model, "--law", "p", "--lead", "2", "--iterations", "5", "-o", pdf, "-q"], capsys)
    assert code == 0 and err == ""
    results = attached_results(pdf)
    assert results["law"]["kind"] == "p" and results["law"]["lead"] == 2
    assert all(run["law"]["lead"] == 2 for run in results["learning"])
    assert results["gain"]["source"] == "the model's proposed gain"


def test_gradient_step_on_the_command_line_is_the_laws_absolute_step(capsys):
    """--law gradient --step B runs GradientLaw(beta=B), as IterativeLearningControl2.jl's GradientILC(beta)."""
    import symilc

    assert main(["learn", "double_mass_servo", "--law", "gradient", "--step", "500", "--fixed-x0", "--iterations", "4",
                 "--tol", "10", "--json", "-q"]) == 0
    cli = json.loads(capsys.readouterr().out)["error_sup"]
    servo = symilc.load_problem("double_mass_servo")
    api = symilc.learn(servo, symilc.GradientLaw(servo, beta=500.0, initial_state=False), iterations=4, progress=False)
    assert np.allclose(cli, api.error_sup, rtol=1e-12, atol=0)


@pytest.mark.parametrize("law", ["gradient", "model-free"])
@pytest.mark.parametrize("step", ["-5", "0", "nan"])
def test_a_step_that_is_not_positive_is_refused_naming_the_option(law, step, capsys):
    assert main(["learn", "double_mass_servo", "--law", law, "--step", step, "--iterations", "2", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("symilc learn: --step: is ")
