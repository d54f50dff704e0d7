"""Text a user gives reaches the PDF literally: typst-special payloads in every such field, and the report builds."""

import json
import re
import unicodedata

import pypdf
import pytest

import symilc
from symilc.mathfmt import escape

PAYLOADS = [
    "$x$", "$", "$$ a $", "#eval(\"1+1\")", "#read(\"/etc/passwd\")", "#set text(red)", "#{ panic() }",
    "*bold* _it_", "`raw`", "```py x```", "<label> @ref", "= heading", "- item", "+ enum", "1. enum", "/ term: desc",
    "// comment", "/* block", "*/", "\\", "\\u{41}", "\\$\\#", "~nbsp~", "'single' \"double\"", "--- -- -? ...",
    "sum_(i=1)^n alpha beta", "x^2 <= 1 >= 0", "https://example.com/a_b", "][", "{ }", "(( unbalanced", ")",
    "a" * 300, "supercalifragilisticexpialidocious" * 4, "#", "@", "é ü ß Ω Ж", "1_000 0x10 1e400", "NaN inf",
]


def _pdf_text(path) -> str:
    reader = pypdf.PdfReader(path)
    pages = [page.extract_text() for page in reader.pages]
    pages = [re.sub(r"\n\s*\d+ / \d+\s*$", "", page) for page in pages]   # the page numbers at the foot
    pages[1:] = [re.sub(r"^\s*symilc report: [^\n]*\n", "", page) for page in pages[1:]]   # the running heads
    text = "".join(pages)
    return "".join(unicodedata.normalize("NFKC", text).split())   # ligatures as letters, line breaks gone


def _tagged(tag: str) -> str:
    """Every payload in one text, each behind its field's tag (so each field is found on its own)."""
    return " | ".join(f"{tag}{i}: {p}" for i, p in enumerate(PAYLOADS))


def _found(text: str, tag: str) -> list[str]:
    """The payloads of ``tag`` missing from the PDF text."""
    return [p for i, p in enumerate(PAYLOADS) if "".join(f"{tag}{i}: {p}".split()) not in text]


@pytest.fixture(scope="module")
def problem():
    return symilc.load_problem("uncertain_gain")


def test_escape_shows_every_character_and_nothing_else():
    for payload in PAYLOADS:
        escaped = escape(payload)
        assert escaped.replace("\\", "") == payload.replace("\\", "")
    assert escape("a\nb\r\nc\x00d") == "a b cd"


def test_every_user_field_shows_every_payload_literally(problem, tmp_path):
    """Failure and skip reasons of every analysis, a gain's whole record (text where numbers belong too) and the
    gain file's path: one report with every payload in each; the report builds and each payload is in its text."""
    info = {"synthesized": True, "rho": _tagged("RHO"), "rho_xd": _tagged("XD"), "rho0": 0.5,
            "structure": _tagged("STRUCT"), "norm": _tagged("NORM"), "scenarios": _tagged("SCEN")}
    gain = symilc.Gain("constant", [[0.5]], problem.horizon, info=info)
    failed = {"verification": _tagged("VERIFY"), "synthesis": _tagged("SYNTH")}
    skipped = {"learning": _tagged("LEARN")}
    path = symilc.write_report(problem, tmp_path / "payloads.pdf", gain=gain, failed=failed, skipped=skipped)
    text = _pdf_text(path)
    for tag in ("RHO", "XD", "STRUCT", "NORM", "SCEN", "VERIFY", "SYNTH", "LEARN"):
        assert _found(text, tag) == [], tag
    results = json.loads(pypdf.PdfReader(path).attachments["results.json"][0])
    assert results["analyses"]["failed"]["verification"] == failed["verification"]   # whole in the attachment


def test_a_gain_path_and_a_skip_reason_of_every_analysis(problem, tmp_path):
    folder = tmp_path / "$x$ #eval(1) *b* _i_ [a] ~ 'q' -- ..."
    folder.mkdir()
    gain_file = symilc.Gain("constant", [[0.5]], problem.horizon).save(folder / "gain `raw` @ref <l>.json", problem)
    skipped = {name: _tagged(name.upper()) for name in ("verification", "synthesis", "learning")}
    path = symilc.write_report(problem, tmp_path / "path.pdf", gain=str(gain_file), skipped=skipped)
    text = _pdf_text(path)
    assert "".join(str(gain_file).split()) in text
    for name in skipped:
        assert _found(text, name.upper()) == [], name


def test_a_model_name_with_payloads(tmp_path):
    plant = symilc.Plant(1, 1, 1, name=" ".join(PAYLOADS[:20]))
    plant.set_dynamics(f=-plant.x + 0 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.1), delay=0.05,
                             x0=[1.0])
    skipped = {name: "not asked" for name in ("verification", "synthesis", "learning")}
    text = _pdf_text(symilc.write_report(problem, tmp_path / "name.pdf", gain=[[0.5]], skipped=skipped))
    assert "".join(plant.name.split()) in text


def test_a_gain_whose_rho_is_text_still_reports(problem, tmp_path, capsys):
    """A gain file whose info.rho is a string: `symilc report` builds the PDF and shows the string as written."""
    gain = symilc.Gain("constant", [[0.5]], problem.horizon, info={"synthesized": True, "rho": "about 0.8"})
    gain_file = gain.save(tmp_path / "gain.json", problem)
    from symilc.cli import main

    code = main(["report", "uncertain_gain", "--gain", str(gain_file), "-o", str(tmp_path / "r.pdf"),
                 "--skip", "verification", "--skip", "synthesis", "--skip", "learning"])
    assert code == 0, capsys.readouterr().err
    assert "=about0.8;structureNone" in _pdf_text(tmp_path / "r.pdf")
