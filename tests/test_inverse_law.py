"""The inverse-model law u_{k+1} = S Q S (u_k + gamma L e_k): the exact linear case in closed form, its transpose,
and verify's predicted rate against a 30-iteration run."""

import numpy as np
import pytest

import symilc
from symilc.inverse_law import InverseLaw
from symilc.law_protocol import capabilities
from symilc.problem import load_model_module as load_model
from symilc.rates import contraction_rate


@pytest.fixture(scope="module")
def linear():
    return load_model("linear_delay").problem()


def test_with_the_exact_model_one_update_scales_the_error_by_one_minus_gamma(linear):
    """A linear plant and its exact lifted inverse: e_{k+1} = (1 - gamma) e_k on every sample an input reaches."""
    law = InverseLaw(linear, gamma=0.3, delay=linear.delay, R=1e-12)
    u0 = 0.1 * np.random.default_rng(0).standard_normal(linear.u0.shape)
    first = symilc.simulate(linear, u0)
    e0 = linear.reference_samples() - first.y
    u1, x1 = law.update(u0, first.y, linear.x0)
    e1 = linear.reference_samples() - symilc.simulate(linear, u1, x0=x1).y
    assert np.allclose(x1, linear.x0)                                        # a fixed reset
    assert np.max(np.abs(e1[1:] - 0.7 * e0[1:])) <= 1e-6 * np.max(np.abs(e0))
    assert np.allclose(e1[0], e0[0])                                        # y(0) is not reached by any input


def test_the_transpose_is_exact_and_the_law_declares_what_it_offers(linear):
    law = InverseLaw(linear, gamma=0.5, q_filter=20.0)
    rng = np.random.default_rng(1)
    du, dy = rng.standard_normal(linear.u0.shape), rng.standard_normal((linear.N + 1, 2))
    wu, wx0 = rng.standard_normal(linear.u0.shape), rng.standard_normal(2)
    dx0 = rng.standard_normal(2)
    un, xn = law.linear_update(du, dy, dx0)
    gu, gy, gx0 = law.linear_update_transpose(wu, wx0)
    assert np.sum(un * wu) + xn @ wx0 == pytest.approx(np.sum(du * gu) + np.sum(dy * gy) + dx0 @ gx0, rel=1e-10)
    P_u, P_e = law.lifted()
    assert np.allclose(P_u @ du.ravel() - P_e @ dy.ravel(), un.ravel(), atol=1e-10)
    offers = capabilities(law)
    assert offers.transpose and offers.local and offers.affine and not offers.causal and offers.gain is None


@pytest.mark.parametrize("q_filter", [None, 20.0, "first-order"])
def test_verify_predicts_the_rate_of_a_30_iteration_run(linear, q_filter):
    """Designed on a model with the delayed coupling 10 % off (a = 1.1, true 1); the rate of ||e_{k+1} - e_k||
    over 30 trials (Q leaves a fixed error floor) within 10 % of the sampled map's radius at the true delay.
    With either kind of Q: Butterworth(4) at 20 rad/s, or the first-order zero-state Q at 20 rad/s."""
    if q_filter == "first-order":
        q_filter = symilc.FirstOrderQFilter(20.0, linear.sample_time)
    law = InverseLaw(linear, gamma=0.5, params=[1.1], q_filter=q_filter)
    verdict = symilc.verify(linear, law=law, delays=[linear.delay], confirm=0, progress=False)
    (sampled,) = verdict.results["sampled"].values()
    assert verdict.converges is True and sampled.error_norm < 1
    run = symilc.learn(linear, law, iterations=30, progress=False, keep="all")
    steps = np.sqrt(np.sum(np.diff(run.e, axis=0) ** 2, axis=(1, 2)))
    measured = contraction_rate(steps, floor=1e-12).rate
    assert measured == pytest.approx(sampled.rate, rel=0.1)


def test_bad_input_names_the_field(linear):
    for value in (0.0, 2.0, "fast"):
        with pytest.raises(symilc.SymilcError, match="gamma"):
            InverseLaw(linear, gamma=value, compile=False)
    law = InverseLaw(linear, compile=False)
    with pytest.raises(symilc.SymilcValueError, match="y_k"):
        law.update(linear.u0, np.zeros((3, 2)), linear.x0)


def test_a_p_type_law_with_a_lead_reads_the_error_that_many_samples_ahead(linear):
    law = symilc.PTypeLaw(linear, lead=3)
    rng = np.random.default_rng(2)
    u, y = rng.standard_normal(linear.u0.shape), rng.standard_normal((linear.N + 1, 2))
    e = linear.reference_samples() - y
    ahead = np.vstack([e[3:], np.repeat(e[-1:], 3, axis=0)])                    # e[N] held past the end
    gamma = law.learning_matrix(linear.timepts)
    assert np.allclose(law.update(u, y, linear.x0)[0], u + np.einsum("imr,ir->im", gamma, ahead))
    assert not law.causal
    with pytest.raises(symilc.SymilcValueError, match="lead"):
        symilc.PTypeLaw(linear, lead=0)


@pytest.mark.parametrize("lead", [1, 2])
def test_a_p_type_law_is_causal_exactly_when_its_lifted_map_reads_at_most_one_sample_ahead(linear, lead):
    """``causal`` against the formed P_e: u_{k+1}[i] reads e_k[j] for j <= i + 1 only with lead 1."""
    law = symilc.PTypeLaw(linear, lead=lead)
    _, P_e = law.lifted()
    m, r = linear.plant.m, linear.plant.r
    rows, cols = np.nonzero(P_e)
    ahead = int(np.max(cols // r - rows // m))
    assert ahead == lead and law.causal is (ahead <= 1) and capabilities(law).causal is law.causal


def test_the_matrix_free_map_agrees_with_the_formed_one(linear):
    """The inverse law (and a norm-optimal law) on the operator path: L and L^T by products, x(0) left fixed."""
    from symilc.desired import desired_trajectory, resample
    from symilc.lifted import sampled_map

    near = resample(linear, desired_trajectory(linear), linear.timepts, linear.delay)
    for law in (InverseLaw(linear, gamma=0.5, params=[1.1], q_filter=20.0),
                symilc.NormOptimalLaw(linear, R=1e-4, params=[1.2], initial_state=False)):
        dense = sampled_map(linear, law, linear.delay, near, method="dense")
        free = sampled_map(linear, law, linear.delay, near, method="operator")
        assert free.method == "operator" and free.decision == dense.decision == "converges"
        assert free.rate == pytest.approx(dense.rate, rel=1e-3)


def test_the_cli_selects_the_first_order_q(linear, capsys):
    """--q-filter CUTOFF --q-kind first-order is InverseLaw(q_filter=FirstOrderQFilter(CUTOFF, dT)); --q-kind alone,
    or with a law without Q, is one line naming the field (exit 2)."""
    import json

    from symilc.cli import main

    code = main(["learn", "linear_delay", "--law", "inverse", "--q-filter", "20", "--q-kind", "first-order",
                 "--iterations", "4", "--json", "-q"])
    out = json.loads(capsys.readouterr().out)
    law = InverseLaw(linear, q_filter=symilc.FirstOrderQFilter(20.0, linear.sample_time))
    run = symilc.learn(linear, law, iterations=4, progress=False)
    assert code == 1 and out["error_sup"] == pytest.approx(run.error_sup.tolist(), rel=1e-9)
    assert main(["verify", "linear_delay", "--law", "inverse", "--q-filter", "20", "--q-kind", "first-order",
                 "--delays", str(linear.delay), "--confirm", "0", "--start", "0"]) == 0
    hint = [line for line in capsys.readouterr().out.splitlines() if line.startswith("next:")]
    assert hint and "learn linear_delay --law inverse --q-filter 20 --q-kind first-order" in hint[0]
    for argv, field in ((["--law", "inverse", "--q-kind", "first-order"], "--q-kind"),
                        (["--law", "noilc", "--q-filter", "20", "--q-kind", "first-order"], "--q-filter"),
                        (["--law", "noilc", "--q-kind", "first-order"], "--q-kind")):
        assert main(["learn", "linear_delay", *argv, "--iterations", "2", "-q"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f": {field}: " in err[0]
