"""``symilc reproduce seed`` end to end (few iterations), in this process and from an installed wheel."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import symilc
from symilc.cli import main
from symilc.reproduce import BOUND_SETS, rho_along_xd

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS = 3
PAPER = [1, 2, 3, 4]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    code = main(["reproduce", "seed", "--iterations", str(ITERATIONS), "--outdir", str(out)])
    return code, out, json.loads((out / "reproduce_seed.json").read_text())


def test_reproduce_writes_every_figure_and_the_summary(reproduced, capsys):
    code, out, summary = reproduced
    assert code == 0 and summary["iterations"] == ITERATIONS and summary["tolerance"] == 1e-3
    paper = [f for f in summary["figures"] if "paper_figure" in f]
    assert [(f["model"], f["paper_figure"]) for f in paper] == [("seed example", k) for k in PAPER] + [
        ("well-posed example", k) for k in PAPER]
    assert [f["bounds"] for f in paper[:4]] == [list(BOUND_SETS[0])] * 2 + [list(BOUND_SETS[1])] * 2
    assert [f["disturbances"] for f in paper[:4]] == [True, False, True, False]
    names = sorted(Path(f["figure"]).name for f in summary["figures"])
    assert names == sorted([f"{m}_fig{k}.png" for m in ("seed", "wellposed") for k in PAPER]
                           + ["wellposed_without_q.png", "wellposed_trial_varying_noise.png", "stable_variant.png"])
    for name in [*names, "delay_width.png"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for figure in paper:
        assert [r["delay"] for r in figure["runs"]] == pytest.approx(
            [figure["bounds"][0], sum(figure["bounds"]) / 2, figure["bounds"][1]])
        for run in figure["runs"]:
            assert 1 <= len(run["error_sup"]) <= ITERATIONS and run["iterations"] == len(run["error_sup"])


def test_reproduce_first_trial_errors(reproduced):
    """The first trial runs u = 0, whatever the law: its sup error is the same at every delay of a figure, up to
    the delay's own effect, and is at least |y_d(0) - y(0)| with y(0) = g(x(0)) computed here by hand."""
    _, _, summary = reproduced
    seed = symilc.load_problem("seed_example")
    x1, x2 = seed.x0
    y0 = np.array([2 * x1 * np.sin(x2), x2 * np.cos(x1)])      # g of the printed example
    e0 = np.max(np.abs(np.array([2 * 0**2 - 3, 1 + 0**3]) - y0))  # y_d(0) = [-3, 1]
    for figure in summary["figures"][:4]:
        for run in figure["runs"]:
            assert run["error_sup"][0] >= e0 - 1e-12


def test_reproduce_wellposed_gains_meet_condition_7(reproduced):
    _, _, summary = reproduced
    wellposed = symilc.load_problem("wellposed_example")
    for bounds in BOUND_SETS:
        gain = symilc.Gain.from_dict(summary["wellposed_gains"][f"{bounds[0]}-{bounds[1]}"])
        assert np.max(rho_along_xd(wellposed, gain, bounds)) < 1
    widths = [row["width"] for row in summary["delay_width"]["cases"]]
    assert widths == [0.0, 0.02, 0.06, 0.03, 0.03]


def test_reproduce_rejects_bad_iterations(tmp_path, capsys):
    assert main(["reproduce", "seed", "--iterations", "0", "--outdir", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("symilc reproduce: iterations: is 0; ")


def test_an_installed_wheel_reproduces_and_reports(tmp_path):
    """Built with pip wheel, installed outside the checkout, run from another folder: no file of the checkout is read."""
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    build = subprocess.run([*pip, "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist")],
                           capture_output=True, text=True, check=True)
    assert "warning" not in (build.stdout + build.stderr).lower()
    (wheel,) = (tmp_path / "dist").glob("symilc-*.whl")
    source = {path.relative_to(ROOT).as_posix() for path in (ROOT / "symilc").rglob("*")
              if path.is_file() and "__pycache__" not in path.parts}
    source |= {f"symilc/models/{path.name}" for path in (ROOT / "models").glob("*.py")}   # models/ ships as data
    missing = source - set(zipfile.ZipFile(wheel).namelist())
    assert not missing, f"not packaged: {sorted(missing)}"   # the templates, models and report template included
    site = tmp_path / "site"
    install = subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], capture_output=True,
                             text=True, check=True)
    assert "warning" not in (install.stdout + install.stderr).lower()
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run([sys.executable, "-c", "import symilc, symilc.shipped as s; print(s.folder()); "
                            "print(symilc.load_problem('wellposed_example').name)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True)
    folder, name = where.stdout.split("\n")[:2]
    assert Path(folder) == site / "symilc" / "models" and name == "well-posed example"
    symilc_cli = str(site / "bin" / "symilc")
    run = subprocess.run([symilc_cli, "reproduce", "seed", "--iterations", "2", "--outdir", "out"], cwd=work, env=env,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    summary = json.loads((work / "out" / "reproduce_seed.json").read_text())
    assert len([f for f in summary["figures"] if "paper_figure" in f]) == 8
    report = subprocess.run([symilc_cli, "report", "seed_example", "-o", "x.pdf", "--skip", "verification",
                             "--skip", "learning"], cwd=work, env=env, capture_output=True, text=True)
    assert report.returncode == 0, report.stderr
    assert (work / "x.pdf").read_bytes()[:5] == b"%PDF-"
