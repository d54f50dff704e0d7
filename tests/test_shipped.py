"""The shipped-model registry (a leaf), the one loader for shipped and user models, and the deprecated API names."""

import ast
import warnings
from pathlib import Path

import casadi as ca
import pytest

import symilc
import symilc.shipped as shipped
from symilc.errors import SymilcValueError

ROOT = Path(__file__).resolve().parents[1]


def test_the_registry_lists_the_top_level_models_folder():
    on_disk = sorted(p.stem for p in (ROOT / "models").glob("*.py"))
    assert shipped.names() == on_disk and "wellposed_example" in on_disk
    assert shipped.model_file("linear_delay") == ROOT / "models" / "linear_delay.py"
    assert shipped.model_file("mine.py") == Path("mine.py")          # not a shipped name: a path


def test_the_registry_is_a_leaf_and_problem_does_not_import_the_models():
    tree = ast.parse((ROOT / "symilc" / "shipped.py").read_text())
    imported = {a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    assert not any(name.startswith("symilc") for name in imported), imported
    problem_src = (ROOT / "symilc" / "problem.py").read_text()
    assert "symilc.models" not in problem_src and not (ROOT / "symilc" / "models").exists()


def test_a_misspelt_shipped_name_gets_a_did_you_mean():
    with pytest.raises(SymilcValueError, match="did you mean 'wellposed_example'"):
        symilc.load_problem("wellposed_exampel")
    assert shipped.closest("nothing_like_it_at_all") is None


def test_every_shipped_model_has_a_summary_line():
    for name in shipped.names():
        assert shipped.summary(name), name


def test_a_summary_is_a_whole_sentence_of_the_docstring(tmp_path, monkeypatch):
    """"e.g." inside a parenthesis does not end the sentence, and the colon before an equation is not listed."""
    (tmp_path / "abbreviated.py").write_text('"""A plant (as identified, e.g. the MathWorks examples):\n\n'
                                             '    x\' = -x + u\n\nMore."""\n', encoding="utf-8")
    (tmp_path / "colon.py").write_text('"""A plant of relative degree two:\n\n    x1\' = x2\n"""\n', encoding="utf-8")
    (tmp_path / "two.py").write_text('"""First sentence. Second: more."""\n', encoding="utf-8")
    monkeypatch.setattr(shipped, "model_file", lambda name: tmp_path / f"{name}.py")
    assert shipped.summary("abbreviated") == "A plant (as identified, e.g. the MathWorks examples)"
    assert shipped.summary("colon") == "A plant of relative degree two"
    assert shipped.summary("two") == "First sentence"


X_DELAYED_MODEL = '''
import casadi as ca
import symilc

def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="old api")
    x, xd, t = plant.x, plant.x_delayed, plant.t
    plant.set_dynamics(f=-x + 0.3 * xd, B=ca.DM(1.0))
    plant.set_output(g=x)
    return symilc.Problem(plant, reference=ca.sin(t), horizon=1.0, sample_time=0.1, delay_bounds=(0.02, 0.05),
                          x0=[0.0], gain=0.5)
'''


def test_a_model_written_with_x_delayed_runs_with_a_deprecation_warning(tmp_path):
    path = tmp_path / "old_api.py"
    path.write_text(X_DELAYED_MODEL)
    with pytest.warns(DeprecationWarning, match="x_tau"):
        problem = symilc.load_problem(path)
    # the alias is the delay symbol itself: f depends on x(t - tau) exactly as with x_tau
    f = ca.Function("f", [problem.plant.x, problem.plant.x_tau], [problem.plant.f])
    assert float(f(1.0, 2.0)) == pytest.approx(-1.0 + 0.6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert problem.plant.x_tau.shape == (1, 1)   # the new name warns about nothing
