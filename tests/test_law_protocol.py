"""The law capability protocol: every law declares what it offers, no caller probes attributes, and
compare_laws lives above the laws (its old name warns)."""

import ast
from pathlib import Path

import numpy as np
import pytest

import symilc
from symilc.law_protocol import UPDATE_ONLY, LawCapabilities, capabilities
from symilc.problem import load_model_module as load_model

PACKAGE = Path(symilc.__file__).parent


@pytest.fixture(scope="module")
def linear():
    return load_model("linear_delay").problem(horizon=0.5)


def test_each_law_declares_its_capabilities(linear):
    paper = symilc.PaperLaw(linear, q_filter=10.0)
    offers = capabilities(paper)
    assert offers.transpose and offers.affine and not offers.local and not offers.causal
    assert offers.gain is paper.gain and offers.q_filter is paper.q_filter
    assert offers.anticipation == linear.delay_bounds
    d_type = capabilities(symilc.DTypeLaw(linear))
    assert d_type.causal and d_type.anticipation is None
    noilc = capabilities(symilc.NormOptimalLaw(linear, compile=False))
    assert noilc.local and noilc.transpose and noilc.jacobians and not noilc.program and noilc.gain is None
    newton = capabilities(symilc.NewtonLaw(linear, compile=False))
    assert newton.local and not newton.transpose       # its J follows the trial: no fixed transpose
    bounded = capabilities(symilc.NormOptimalLaw(linear, u_max=50.0, compile=False))
    assert bounded.program and not bounded.transpose and not bounded.jacobians


def test_a_users_law_offers_update_alone():
    class Mine:
        def update(self, u, y, x0):
            return u, x0

        def linear_update_transpose(self, wu, wx0):   # not declared: the protocol does not guess
            raise AssertionError

    assert capabilities(Mine()) is UPDATE_ONLY and UPDATE_ONLY == LawCapabilities()


def test_no_module_probes_a_law_for_attributes():
    """The callers read ``capabilities(law)``; a hasattr/getattr on a law is the probe the protocol replaces."""
    probes = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id in ("hasattr", "getattr") and node.args
                    and isinstance(node.args[0], ast.Name) and "law" in node.args[0].id):
                probes.append(f"{path.name}:{node.lineno}")
    assert probes == []


def test_compare_laws_moved_and_its_old_name_warns():
    from symilc import comparison, model_laws

    with pytest.warns(DeprecationWarning, match="symilc.comparison.compare_laws"):
        old = model_laws.compare_laws
    assert old is comparison.compare_laws
    with pytest.warns(DeprecationWarning):
        assert model_laws.LawComparison is comparison.LawComparison
    with pytest.raises(AttributeError):
        model_laws.no_such_name   # noqa: B018
    assert np.isfinite(comparison.UNLEARNABLE)


def test_compare_laws_runs_and_certifies_the_new_laws(linear):
    """The inverse-model and model-free laws side by side with the others, each certified by its sampled map; the
    model-free law's extra experiments are counted."""
    from symilc.comparison import compare_laws

    out = compare_laws(linear, q_filter=20.0, iterations=30, model_iterations=10)
    rows = dict(zip(out.names, zip(out.radius, out.error_norm, out.experiments, out.error_sup, strict=True),
                    strict=True))
    inverse = rows["inverse model (gamma 0.5, Q 20 rad/s)"]
    free = rows["model-free (step 1/||G||^2)"]
    assert inverse[0] < 1 and inverse[1] < 1 and inverse[2] == 10
    assert free[0] < 1 and free[2] == 10 + 2 * 9 and free[3][-1] < free[3][0]
    assert out.to_dict()["experiments"] == out.experiments


def test_a_study_runs_the_model_based_and_inverse_laws(linear):
    """Their design models hold compiled trial derivatives: a study pickles them as the call that rebuilds them."""
    from symilc.inverse_law import InverseLaw

    for law in (InverseLaw(linear, q_filter=20.0), symilc.NormOptimalLaw(linear)):
        result = symilc.study(linear, law, samples=1, what="verify", workers=1, progress=False)
        assert result.columns["converged"].tolist() == [True] and result.columns["radius"][0] < 1
