"""The PDF report: contents (via pypdf), attachment, determinism, atomic writing, bad input."""

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pypdf
import pytest

import symilc
import symilc.files
from symilc import pipeline, report
from symilc.cli import main
from symilc.gain import Gain
from symilc.mathfmt import prose


@dataclass
class Check:
    name: str
    value: object
    threshold: object
    status: str
    evidence: str = ""
    where: object = None


@dataclass
class Verdict:
    checks: list
    verdict: str


@dataclass
class Synthesis:
    gain: object
    rho: float
    solver_status: str = "optimal"
    message: str = "fine-grid sup within 1e-6 of the optimum"
    active_times: np.ndarray = field(default_factory=lambda: np.array([0.0, 2.5, 7.25]))


@dataclass
class Run:
    error_sup: np.ndarray
    success: bool
    message: str
    timepts: np.ndarray
    y: np.ndarray
    u: np.ndarray
    delay: float | None = None
    disturbances: bool | None = None
    metadata: dict = field(default_factory=dict)


def fake_run(problem, iterations=12, delay=None, disturbances=None, success=True, message=""):
    t = problem.timepts
    yd = problem.reference_samples(t)
    fade = np.exp(-np.arange(iterations) / 3.0)[:, None, None]
    y = yd[None] * (1 - fade)
    u = np.sin(t)[None, :, None] * (1 - fade) * np.ones((1, 1, problem.plant.m))
    err = np.max(np.abs(yd[None] - y), axis=(1, 2))
    return Run(err, success, message, t, y, u, delay, disturbances)


@pytest.fixture(scope="module")
def linear():
    return symilc.load_problem("linear_delay")


@pytest.fixture(scope="module")
def full(linear, tmp_path_factory):
    """A report of the linear plant with every section fed."""
    verdict = Verdict([
        Check("Condition (7): sup rho(t)", 0.6123, 1.0, "pass", "2-norm on 4001 points", "t = 1.25"),
        Check("Initial-state factor rho_0", 0.25, 1.0, "pass", "exact, 2 x 2"),
        Check("Sampled map spectral radius", 1.3204, 1.0, "fail", "faithful scheme", "tau = 0.02"),
        Check("Assumption 2: bounded g_x", None, None, "unknown", "growth flagged"),
    ], "does not converge: the sampled map's spectral radius 1.32 exceeds 1")
    L = np.array([[0.4321, -0.0123], [0.0456, 0.5678]])
    synthesis = Synthesis(Gain.constant(L, linear.horizon), 0.4567)
    runs = [fake_run(linear, delay=tau, disturbances=dist) for tau in (0.02, 0.05) for dist in (True, False)]
    runs.append(fake_run(linear, 5, 0.037, True, success=False, message="trial 5 left the state bound at t = 1.2"))
    path = tmp_path_factory.mktemp("full") / "linear.pdf"
    t = np.linspace(0.0, linear.horizon, 101)
    rho_curve = (t, 0.5 + 0.1 * np.sin(t))
    spectral = ([0.02, 0.035, 0.05], [0.81, 0.7777, 0.83])
    symilc.write_report(linear, path, verdict=verdict, synthesis=synthesis, learning=runs, rho_curve=rho_curve,
                        spectral=spectral)
    return path, verdict, synthesis, runs


def text_of(path) -> str:
    reader = pypdf.PdfReader(path)
    return "\n".join(page.extract_text() for page in reader.pages)


def attachment(path) -> dict:
    reader = pypdf.PdfReader(path)
    (data,) = reader.attachments["results.json"]
    return json.loads(data)


def test_full_report_text(full):
    path, verdict, synthesis, runs = full
    text = text_of(path)
    assert "linear delay plant" in text
    for check in verdict.checks:   # the words of each check; its formulas are typeset (issue 14)
        assert check.name.split(":")[0].split(" rho")[0].split(" g_x")[0] in text
    assert "sup rho(t)" not in text and "rho_0" not in text and "g_x" not in text
    assert "sup𝜌(𝑡)" in text and "𝜌0" in text
    assert verdict.verdict in text
    assert "0.4567" in text                          # rho*
    for value in ("0.4321", "0.0123", "0.0456", "0.5678"):   # L as typeset
        assert value in text
    assert "1.32" in text and "fails" in text         # the failed row in words
    assert "trial 5 left the state bound" in text    # the failed learning run in words


def test_full_report_vector_only(full):
    reader = pypdf.PdfReader(full[0])
    assert len(reader.pages) >= 3
    for page in reader.pages:
        assert not page.images


def test_full_report_attachment(full):
    path, verdict, synthesis, runs = full
    data = attachment(path)
    assert data["model"] == "linear delay plant"
    assert data["synthesis"]["rho"] == synthesis.rho
    assert data["synthesis"]["active_times"] == synthesis.active_times.tolist()
    assert data["gain"]["coefficients"] == synthesis.gain.coefficients.tolist()
    assert data["verdict"]["verdict"] == verdict.verdict
    assert data["verdict"]["checks"] == [
        {"name": c.name, "value": c.value, "threshold": c.threshold, "status": c.status, "evidence": c.evidence,
         "where": c.where} for c in verdict.checks]
    assert [r["error_sup"] for r in data["learning"]] == [r.error_sup.tolist() for r in runs]
    assert [r["success"] for r in data["learning"]] == [r.success for r in runs]
    assert data["spectral"] == {"delays": [0.02, 0.035, 0.05], "radius": [0.81, 0.7777, 0.83]}
    (curve,) = data["rho_curves"]
    assert np.allclose(curve["rho"], 0.5 + 0.1 * np.sin(curve["timepts"]))


def test_full_report_figures(full):
    text = text_of(full[0])
    assert "against the bound 1" in text and "Spectral radius of the sampled" in text
    assert "Tracking error" in text and "Outputs" in text and "Inputs" in text


def test_missing_results_say_not_run(linear, tmp_path):
    path = symilc.write_report(linear, tmp_path / "bare.pdf")
    text = text_of(path)
    assert "verification was not run" in text
    assert "No synthesis was run" in text
    assert "No learning runs were given" in text
    for what in ("Verification", "Synthesis", "Learning"):
        assert f"{what}: not run." in text


def test_skipped_reasons(linear, tmp_path):
    path = symilc.write_report(linear, tmp_path / "r.pdf", skipped={"synthesis": "the model gives no x_d"})
    assert "Synthesis: not run (the model gives no x_d)." in text_of(path)   # a reason is shown as given
    with pytest.raises(symilc.SymilcValueError, match="^skipped: "):
        symilc.write_report(linear, tmp_path / "s.pdf", skipped={"synth": "typo"})
    data = attachment(path)
    assert data["verdict"] is None and data["synthesis"] is None and data["learning"] is None
    assert data["gain"]["source"] == "the model's proposed gain"


def test_seed_model_gain_typeset(tmp_path):
    problem = symilc.load_problem("seed_example")
    path = symilc.write_report(problem, tmp_path / "seed.pdf")
    text = text_of(path)
    assert "seed example" in text
    assert "0.01" in text and "0.02" in text          # L = diag(0.01, 0.02) B(t), typeset from the expression
    assert not any(page.images for page in pypdf.PdfReader(path).pages)


def test_time_varying_gain_plotted(linear, tmp_path):
    gain = Gain("poly", np.arange(12.0).reshape(3, 2, 2) / 10, linear.horizon)
    path = symilc.write_report(linear, tmp_path / "poly.pdf", gain=gain)
    text = text_of(path)
    assert "Legendre polynomial of degree 2" in text
    for value in ("0.1", "0.5", "1.1"):              # the coefficient matrices C_0, C_1, C_2 as typeset
        assert value in text
    data = attachment(path)
    assert data["gain"]["structure"] == "poly"
    assert np.allclose(data["gain"]["samples"]["values"], gain.evaluate(data["gain"]["samples"]["timepts"]))


def test_long_evidence_clipped_in_pdf_whole_in_json(linear, tmp_path):
    evidence = "left out: " + ", ".join(f"u[{i}][0]" for i in range(400))
    verdict = Verdict([Check("sampled map, tau = 0.02", 5.1e22, "< 1", "fail", evidence, "tau = 0.02")], "diverges")
    path = symilc.write_report(linear, tmp_path / "r.pdf", verdict=verdict)
    text = text_of(path)
    assert "u[399][0]" not in text and "in full in the attached results.json" in text
    assert attachment(path)["verdict"]["checks"][0]["evidence"] == evidence


def test_law_described_and_markup_escaped(linear, tmp_path):
    run = fake_run(linear, delay=0.03)
    run.metadata = {"disturbances": False, "law": {"kind": "my*law_#1 $x$ [a] <b>", "derivative": "forward",
                                                   "q_filter": {"cutoff": 10.0, "order": 4}, "initial_state": True}}
    text = text_of(symilc.write_report(linear, tmp_path / "r.pdf", learning=run))
    assert "my*law_#1 $x$ [a] <b>, forward differences, zero-phase Butterworth(4) Q with cutoff 10 rad/s" in text
    assert "without" in text   # labelled from metadata["disturbances"]


def test_same_inputs_same_bytes(linear, tmp_path):
    runs = [fake_run(linear, delay=0.03, disturbances=True)]
    a = symilc.write_report(linear, tmp_path / "a.pdf", learning=runs).read_bytes()
    b = symilc.write_report(linear, tmp_path / "b.pdf", learning=runs).read_bytes()
    assert a == b


def test_same_bytes_across_processes(tmp_path):
    """Two fresh interpreters with different hash seeds write the same PDF."""
    outs = []
    for seed in ("1", "2"):
        target = tmp_path / f"r{seed}.pdf"
        env = dict(os.environ, PYTHONHASHSEED=seed)
        subprocess.run([sys.executable, "-m", "symilc.cli", "report", "seed_example", "-o",
                        str(target), "--skip", "verification", "--skip", "learning"], check=True, env=env,
                       capture_output=True)
        outs.append(target.read_bytes())
    assert outs[0] == outs[1]


def test_template_uses_no_online_package():
    template = (Path(report.__file__).parent / "templates" / "report.typ").read_text()
    assert "@preview" not in template and "#import" not in template


def test_file_mode_follows_umask(linear, tmp_path):
    umask = os.umask(0o022)
    try:
        path = symilc.write_report(linear, tmp_path / "m.pdf")
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_folder_that_cannot_be_created(linear, tmp_path):
    (tmp_path / "a_file").write_text("")
    target = tmp_path / "a_file" / "nope" / "r.pdf"            # under a file: no folder can be made there
    with pytest.raises(symilc.SymilcValueError, match="^output: folder .* cannot be created"):
        symilc.write_report(linear, target)


def test_not_pdf(linear, tmp_path):
    with pytest.raises(symilc.SymilcValueError, match="^output: "):
        symilc.write_report(linear, tmp_path / "r.txt")


def test_wrong_gain_shape_keeps_previous(linear, tmp_path):
    target = tmp_path / "r.pdf"
    symilc.write_report(linear, target)
    before = target.read_bytes()
    bad = tmp_path / "gain.json"
    Gain.constant(np.ones((3, 2)), linear.horizon).save(bad)
    with pytest.raises(symilc.SymilcValueError, match="^gain: "):
        symilc.write_report(linear, target, gain=bad)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gain.json", "r.pdf"]


def test_failed_build_leaves_no_partial_file(linear, tmp_path, monkeypatch):
    target = tmp_path / "r.pdf"
    symilc.write_report(linear, target)
    before = target.read_bytes()

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(symilc.files.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        symilc.write_report(linear, target, learning=[fake_run(linear)])
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["r.pdf"]


def test_typst_warning_is_an_error(linear, tmp_path, monkeypatch):
    real = report._compile

    def with_warning(files):
        files["report.typ"] = b'#set text(font: "No Such Font")\n' + files["report.typ"]
        return real(files)

    monkeypatch.setattr(report, "_compile", with_warning)
    with pytest.raises(RuntimeError, match="warnings are errors"):
        symilc.write_report(linear, tmp_path / "r.pdf")
    assert not list(tmp_path.iterdir())


def test_progress_only_when_asked_or_on_a_terminal(linear, tmp_path, capsys):
    symilc.write_report(linear, tmp_path / "a.pdf")
    assert capsys.readouterr().err == ""             # pytest's stderr is not a terminal
    symilc.write_report(linear, tmp_path / "b.pdf", progress=True)
    err = capsys.readouterr().err
    assert "symilc report:" in err and "typesetting" in err and "writing" in err


def test_format_value():
    assert report.format_value(1420.0) == "1420"
    assert report.format_value(1.42e5) == "1.42×10⁵"
    assert report.format_value(-2.5e-4) == "−2.5×10⁻⁴"
    assert report.format_value(0.7939) == "0.7939"
    assert report.format_value(None) == "–"
    assert report.format_value(float("inf")) == "∞"
    # a value four digits would round to "1" shows its side of 1 (a rate next to "< 1")
    assert report.format_value(1 - 2.0 ** -51) == "1 − 4.4×10⁻¹⁶" and report.format_value(1 + 2e-5) == "1 + 2×10⁻⁵"
    assert report.format_value(1.0) == "1" and report.format_value(0.9996) == "0.9996"


def test_cli_report(tmp_path, capsys):
    target = tmp_path / "linear.pdf"
    assert main(["report", "linear_delay", "-o", str(target), "--iterations", "4"]) == 0
    text = text_of(target)
    assert "linear delay plant" in text
    assert "Synthesis: not run (the model proposes its own gain)." in text


def test_cli_bad_gain_file(tmp_path, capsys):
    bad = tmp_path / "gain.json"
    Gain.constant(np.ones((3, 2)), 2.0).save(bad)
    target = tmp_path / "linear.pdf"
    assert main(["report", "linear_delay", "--gain", str(bad), "-o", str(target)]) == 2
    assert "gain: L is 3 x 2" in capsys.readouterr().err
    assert not target.exists()


def test_cli_folder_that_cannot_be_created(tmp_path, capsys):
    (tmp_path / "a_file").write_text("")
    assert main(["report", "linear_delay", "-o", str(tmp_path / "a_file" / "no" / "x.pdf")]) == 2
    assert "output: folder" in capsys.readouterr().err


def test_real_results_attached(tmp_path):
    """With symilc's own verify, synthesize and learn."""
    from symilc import learn, synthesize, verify

    problem = symilc.load_problem("stable_variant")
    synthesis = synthesize(problem, structure="constant", scenarios="nominal")
    verdict = verify(problem, synthesis.gain)
    run = learn(problem, iterations=5, gain=synthesis.gain, progress=False)
    path = symilc.write_report(problem, tmp_path / "real.pdf", verdict=verdict, synthesis=synthesis, learning=run)
    text, data = text_of(path), attachment(path)
    assert "stable variant" in text
    for check in verdict.checks:   # its words as text, its formulas typeset (no ASCII math in the PDF)
        for word in re.sub(r"\$[^$]*\$", " ", prose(check.name)).replace("\\", "").split():
            assert word in text, (check.name, word)
    assert "||" not in text and "x_d" not in text and "Itilde" not in text
    assert report.format_value(synthesis.rho) in text
    for value in synthesis.gain.coefficients[0].ravel():
        assert report.format_value(abs(value)) in text
    assert data["synthesis"]["rho"] == synthesis.rho
    assert data["gain"]["coefficients"] == synthesis.gain.coefficients.tolist()
    assert data["verdict"]["checks"] == report._jsonable(
        [{k: getattr(c, k) for k in ("name", "value", "threshold", "status", "evidence", "where")}
         for c in verdict.checks])
    assert data["learning"][0]["error_sup"] == run.error_sup.tolist()
    assert not any(page.images for page in pypdf.PdfReader(path).pages)


def test_diverging_run_keeps_y_d_visible(linear, tmp_path):
    run = fake_run(linear, iterations=6)
    run.y[-1] *= 1e8
    run.u[-1] *= 1e8
    run.error_sup = np.max(np.abs(linear.reference_samples(run.timepts)[None] - run.y), axis=(1, 2))
    run.success, run.message = False, "diverged at iteration 6"
    text = text_of(symilc.write_report(linear, tmp_path / "r.pdf", learning=run))
    assert text.count("the vertical axis is logarithmic") == 1   # y only: u_1 = 0 gives u no scale
    assert "diverged at iteration 6" in text


def test_gain_file_from_synthesize_says_how_it_was_found(tmp_path):
    problem = symilc.load_problem("stable_variant")
    result = symilc.synthesize(problem, structure="constant", scenarios="nominal")
    gain_file = result.gain.save(tmp_path / "gain.json")
    target = tmp_path / "r.pdf"
    assert main(["report", "stable_variant", "--gain", str(gain_file), "-o", str(target),
                 "--skip", "verification", "--skip", "learning"]) == 0
    text = text_of(target)
    assert "This gain records its own synthesis" in text and report.format_value(result.rho) in text
    assert "Synthesis: not run (a gain was given)." in text


@pytest.mark.parametrize("kwargs, field, error", [
    (dict(iterations=-1), "iterations", symilc.SymilcValueError),
    (dict(iterations=2.5), "iterations", symilc.SymilcValueError),
    (dict(structure="poly:x"), "structure", symilc.SymilcValueError),
    (dict(structure=3), "structure", symilc.SymilcTypeError),
    (dict(scenarios="everywhere"), "scenarios", symilc.SymilcValueError),
    (dict(scenarios=[["a"]]), "scenarios", symilc.SymilcTypeError),
    (dict(scenarios=np.ones((2, 5))), "scenarios", symilc.SymilcValueError),
    (dict(q_filter="fast"), "q_filter", symilc.SymilcTypeError),
    (dict(q_filter=1e9), "q_filter cutoff", symilc.SymilcValueError),
    (dict(skip="everything"), "skip", symilc.SymilcValueError),
])
def test_report_model_checks_its_options_first(linear, tmp_path, monkeypatch, kwargs, field, error):
    for name in ("synthesize", "verify", "learn_sweep"):
        monkeypatch.setattr(pipeline, name, lambda *a, **k: pytest.fail("an analysis ran"))
    target = tmp_path / "x.pdf"
    with pytest.raises(error, match=f"^{field}: "):
        report.report_model(linear, target, **kwargs)
    assert not target.exists()


def test_report_needs_a_problem_and_a_path(linear, tmp_path):
    with pytest.raises(symilc.SymilcTypeError, match="^model: is a NoneType; "):
        report.report_model(None, tmp_path / "x.pdf")
    with pytest.raises(symilc.SymilcTypeError, match="^problem: is a NoneType; "):
        symilc.write_report(None, tmp_path / "x.pdf")
    with pytest.raises(symilc.SymilcTypeError, match="^output: is a NoneType; "):
        symilc.write_report(linear, None)


@pytest.mark.parametrize("option", [["--iterations", "-1"], ["--structure", "poly:x"], ["--q-filter", "1e9"]])
def test_cli_report_bad_option_exits_2_without_a_file(tmp_path, capsys, option):
    target = tmp_path / "x.pdf"
    assert main(["report", "linear_delay", "-o", str(target), *option]) == 2
    assert capsys.readouterr().err.startswith("symilc report: ")
    assert not target.exists()


# --- typesetting of every gain structure (issue 14) ---------------------------------------------------------
def test_every_gain_structure_is_typeset_and_tiny_coefficients_are_cleaned(compiler_fonts=None):
    import typst

    from symilc.report import _cleaned, _gain_math

    T = 4.0
    pwc = Gain("pwc", [[[1.0]], [[0.5]], [[1e-17]]], T)
    math_text, lhs = _gain_math(pwc, _cleaned(pwc, None), T)
    assert lhs == "L(t)" and math_text == ('cases(1 & "if" 0 <= t < frac(4, 3), 0.5 & "if" frac(4, 3) <= t < '
                                           'frac(8, 3), 0 & "if" frac(8, 3) <= t <= 4)')
    poly = Gain("poly", [[[0.25]], [[1e-17]]], T)
    assert _gain_math(poly, _cleaned(poly, None), T)[0].startswith("0.25 + 0 P_1(s)")
    samples = Gain("samples", [[[1.0]], [[2.0]]], T, timepts=[0.0, 4.0])
    assert _gain_math(samples, samples.coefficients, T)[0] == (
        'cases(1 & "at" t = 0, 2 & "at" t = 4, "linear in between, held outside")')
    assert _gain_math(Gain("pwc", np.ones((9, 1, 1)), T), np.ones((9, 1, 1)), T) == (None, "L")
    fonts = typst.Fonts(include_system_fonts=False, include_embedded_fonts=True)
    compiler = typst.Compiler(font_paths=fonts, ignore_system_fonts=True)
    for gain in (pwc, poly, samples):
        text, lhs = _gain_math(gain, _cleaned(gain, None), T)
        _, warnings = compiler.compile_with_warnings(
            f"#set page(width: auto, height: auto)\n$ {lhs} = {text} $".encode(), format="pdf")
        assert not warnings


def test_names_the_fonts_cannot_show_are_refused_before_any_work(linear, tmp_path):
    cjk = linear.replace(name="水箱 plant")
    with pytest.raises(symilc.SymilcValueError, match="model name: .* cannot show: '水' \\(U\\+6C34\\)"):
        report.report_model(cjk, tmp_path / "r.pdf")
    assert not (tmp_path / "r.pdf").exists()


def test_the_frozen_time_caption_reads_condition_seven_as_the_verdicts_row_does():
    """The caption says (7) fails only where verify's (7) row fails; where that row is undecided on a value 1 to
    within the certificate margin, it says so; without a verdict it reads r(0) itself."""
    from symilc.report import _frozen_reading
    from symilc.verification import Check, Verdict

    def verdict(status, value):
        return Verdict("toy", [Check("(7) sup rho(t)", value, "< 1", status, "", kind="(7)")], "", None)

    assert "(7) itself fails" in _frozen_reading(verdict("fail", 1.2), 1.2)
    assert "(7) is undecided" in _frozen_reading(verdict("unknown", 1.0), 1.0 - 1e-15)
    assert "amplifies" in _frozen_reading(verdict("unknown", 0.9), 0.9)   # undecided by the bound between grid points
    assert "(7) itself fails" in _frozen_reading(None, 1.2) and "amplifies" in _frozen_reading(None, 0.5)
