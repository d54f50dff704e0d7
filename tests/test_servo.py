"""The double-mass servo against IterativeLearningControl2.jl's test suite (test/runtests.jl), built from
python-control with the reference as a held known input.

The peer discretizes the continuous closed loop with a zero-order hold (c2d) and lifts it with its Markov
parameters (a lower-triangular Toeplitz matrix, y_0 = 0 with x(0) = 0); symilc integrates the same continuous
closed loop with the reference and the learned input held between samples, which is the same map up to RK4's
error. Its OptimizationILC(rho, lambda) is symilc's NormOptimalLaw with S = rho (input) and R = lambda (change),
Qe = 1, x(0) fixed; its GradientILC(beta) is GradientLaw(beta=beta); ||E|| is the 2-norm of all samples of the
last trial's error, the law designed on the model (Jl = 1) and run on the "actual" plant (Jl = 1.5).

Its HeuristicILC(Q, L, location) is symilc's InverseLaw with gamma = 0.5 (L = 0.5 G^-1), a vanishing R (the peer's
L is the transfer-function inverse, which on zero initial state is the exact lifted inverse) and the peer's Q,
symilc's ``FirstOrderQFilter`` at cutoff 1 / tau; location :ref is the model file's ``problem(location="reference")``. Its
ModelFreeILC(alpha, beta) is ModelFreeLaw(step=beta, perturbation=alpha).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import symilc
from symilc.cli import main
from symilc.qfilter import QFilter

pytest.importorskip("control")

SAMPLE_TIME = 0.02


def test_the_first_order_q_is_the_peers_zero_order_hold_low_pass_backward_then_forward():
    """The peer's Q = c2d(tf(1, [tau, 1]), Ts) (zero-order hold), run by its lsim_zerophase: lsim from zero state on
    the reversed signal, reversed again, lsim once more. Written here with scipy's cont2discrete and lfilter."""
    from scipy.signal import cont2discrete, lfilter

    q = symilc.FirstOrderQFilter(10.0, SAMPLE_TIME)
    num, den, _ = cont2discrete(([1.0], [0.1, 1.0]), SAMPLE_TIME, method="zoh")
    num, den = np.ravel(num), np.ravel(den)
    u = np.random.default_rng(3).standard_normal((40, 2))
    peer = lfilter(num, den, lfilter(num, den, u[::-1], axis=0)[::-1], axis=0)
    assert np.allclose(q(u, axis=0), peer, rtol=0, atol=1e-13)
    assert np.allclose(q.matrix(40) @ u, peer, rtol=0, atol=1e-13)
    assert np.all(q.matrix(40)[0] == 0.0)


@pytest.fixture(scope="module")
def servo():
    return symilc.load_problem("double_mass_servo")


def _run(problem, law, iterations, load, keep="last"):
    run = symilc.learn_sweep(problem, law, iterations=iterations, params=[load], disturbances=False, progress=False,
                             keep=keep).runs[0]
    assert run.iterations == iterations
    return run


def _last_error_norm(problem, law, iterations, load):
    return float(np.linalg.norm(np.asarray(_run(problem, law, iterations, load).e)[-1]))


def _error_norms(problem, law, iterations, load):
    return np.linalg.norm(np.asarray(_run(problem, law, iterations, load, keep="all").e)[..., 0], axis=1)


def test_the_servo_is_six_states_with_the_reference_a_known_input(servo):
    plant = servo.plant
    assert (plant.n, plant.m, plant.r, plant.known_count) == (6, 1, 1, 1) and plant.is_linear
    assert np.allclose(servo.known[:, 0], servo.reference_samples()[:, 0])


def test_norm_optimal_matches_the_peer(servo):
    law = symilc.NormOptimalLaw(servo, Qe=1.0, R=1e-4, S=1e-5, initial_state=False)
    assert _last_error_norm(servo, law, 5, load=1.0) == pytest.approx(0.5615131021547797, abs=1e-3)


def test_gradient_matches_the_peer(servo):
    law = symilc.GradientLaw(servo, beta=500.0, initial_state=False)
    assert _last_error_norm(servo, law, 10, load=1.0) == pytest.approx(0.8851911872861579, abs=1e-3)


def test_inverse_law_at_the_input_matches_the_peer(servo):
    """HeuristicILC(Q3, 0.5 inv(Gu), :input), Q3 = c2d(tf(1, [0.1, 1]), Ts), five trials: ||E|| 1.4163930.

    The limit R -> 0 of symilc's regularized inverse is reached by R = 1e-14 (R = 1e-12: 1.41700, 1e-14: 1.41656,
    1e-16: 1.41655); what is left, 1.7e-4, is the integrator against the peer's exact zero-order-hold sampling.
    """
    law = symilc.InverseLaw(servo, gamma=0.5, R=1e-14, q_filter=symilc.FirstOrderQFilter(10.0, SAMPLE_TIME))
    norms = _error_norms(servo, law, 5, load=1.0)
    assert np.all(np.diff(norms) < 0)
    assert norms[-1] == pytest.approx(1.416392979780404, abs=5e-4)


def test_inverse_law_at_the_reference_matches_the_peer():
    """HeuristicILC(Q1, 0.5 inv(Gr), :ref), Q1 = c2d(tf(1, [0.05, 1]), Ts), a added to r: ||E|| 0.6358365."""
    from test_plants import shipped_module

    at_reference = shipped_module("double_mass_servo").problem(location="reference")
    law = symilc.InverseLaw(at_reference, gamma=0.5, R=1e-14, q_filter=symilc.FirstOrderQFilter(20.0, SAMPLE_TIME))
    norms = _error_norms(at_reference, law, 5, load=1.0)
    assert np.all(np.diff(norms) < 0)
    assert norms[-1] == pytest.approx(0.6358364794186305, abs=5e-4)


def test_verify_certifies_the_inverse_law_with_the_peers_q(servo):
    """The law of HeuristicILC(Q3, 0.5 inv(Gu), :input) certified by verify, whose rate on the model itself
    (load 0) is the spectral radius of S Q S (I - 0.5 L J) formed here with numpy: L J the projection onto the
    samples the input reaches (J's pseudo-inverse), Q = T T^T from the peer's recursion on basis vectors."""
    from scipy.signal import lfilter

    q = symilc.FirstOrderQFilter(10.0, SAMPLE_TIME)
    law = symilc.InverseLaw(servo, gamma=0.5, R=1e-14, q_filter=q)
    verdict = symilc.verify(servo, law=law, delays=[0.0], confirm=0, start=0, progress=False,
                            budget=symilc.Budget(param_grid=2, refine_steps=1))
    assert verdict.converges is True
    rates = {tuple(s["parameters"]): s["radius"] for s in verdict.to_dict()["scenarios"]}
    J = symilc.linearize_trial(servo).dense()[0]
    count, pole = servo.N + 1, q.pole
    eye = np.eye(count)
    T = lfilter([0.0, 1.0 - pole], [1.0, -pole], eye, axis=0)
    S = eye.copy()
    S[-1] = S[-2]
    M = S @ T @ T.T @ S @ (eye - 0.5 * np.linalg.pinv(J, rcond=1e-13) @ J)
    assert rates[(0.0,)] == pytest.approx(np.max(np.abs(np.linalg.eigvals(M))), rel=1e-3)
    assert max(rates.values()) < 1


def test_butterworth_q_at_the_same_cutoff_does_not_reproduce_the_peer(servo):
    """symilc's own Q at the peer's cutoff (Butterworth(1), 10 rad/s) has nearly the peer's |Q| inside the band,
    yet the error grows over the five trials instead of falling to 1.416, on the actual plant and on the model
    itself alike, so neither the band nor the plant mismatch is the cause. The cause is the first samples: y_1
    reaches the reference's steep start (funnysin(0.02) = 0.098) only through g_1 ~ dT^2 (relative degree two),
    so the exact inverse asks for u_0 of several hundred. The peer's zero-state passes pin Q's first output
    sample to 0 and so never learn it; odd reflection about u_0 passes most of it, and the law's fixed point
    u = Q (u + gamma L e) then keeps a large error, most of it in the first eighth of the trial."""
    butterworth = QFilter(10.0, SAMPLE_TIME, order=1)
    omega = np.array([1.0, 5.0, 10.0])
    assert np.allclose(np.abs(butterworth.frequency_response(omega)),
                       symilc.FirstOrderQFilter(10.0, SAMPLE_TIME).frequency_response(omega), atol=3e-3)
    law = symilc.InverseLaw(servo, gamma=0.5, R=1e-14, q_filter=butterworth)
    for load in (1.0, 0.0):
        run = _run(servo, law, 5, load=load, keep="all")
        norms = np.linalg.norm(np.asarray(run.e)[..., 0], axis=1)
        assert np.all(np.diff(norms) > 0) and norms[-1] > 10 * 1.416392979780404
        e, u = np.asarray(run.e)[-1, :, 0], np.asarray(run.u)[-1, :, 0]
        assert np.sum(e[:e.size // 8] ** 2) > 0.5 * np.sum(e ** 2) and np.argmax(np.abs(u)) == 0 and u[0] > 100


def test_model_free_matches_the_peer(servo):
    """ModelFreeILC(1, 500), ten trials: ||E|| 0.9347317, and the experiments counted. The peer runs three
    rollouts per iteration, also for the update after the last trial (30); symilc skips that unused update:
    10 trials + 2 experiments for each of the 9 updates."""
    run = _run(servo, symilc.ModelFreeLaw(servo, step=500.0, perturbation=1.0), 10, load=1.0, keep="all")
    norms = np.linalg.norm(np.asarray(run.e)[..., 0], axis=1)
    assert np.all(np.diff(norms) < 0)
    assert norms[-1] == pytest.approx(0.9347317369952786, abs=1e-6)
    assert run.metadata["experiments"] == 10 + 2 * 9


def test_two_output_norm_optimal_matches_the_peer():
    """The peer's MIMO test: outputs motor position and velocity, the reference and its central difference, the
    model itself as the plant (no actual)."""
    from test_plants import shipped_module

    two = shipped_module("double_mass_servo").problem(outputs=2)
    assert two.plant.r == 2 and two.plant.known_count == 2
    law = symilc.NormOptimalLaw(two, Qe=1.0, R=1e-4, S=1e-5, initial_state=False)
    assert _last_error_norm(two, law, 5, load=0.0) == pytest.approx(4.906366002179874, abs=1e-3)


def test_verify_certifies_noilc_and_refuses_the_paper_law(capsys):
    code = main(["verify", "double_mass_servo", "--law", "noilc", "--weights", "1", "1e-4", "1e-5", "--fixed-x0",
                 "--confirm", "0", "--json", "-q"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["converges"] is True and "certified by ||M^k||_2 < 1" in out["verdict"]
    assert out["relative_degree"] == [2]
    code = main(["verify", "double_mass_servo", "-q"])
    text = capsys.readouterr().out
    assert code == 1 and "relative degree y_1: 2" in text and "noilc" in text and "gradient" in text


def test_an_unknown_location_names_the_field():
    from test_plants import shipped_module

    with pytest.raises(symilc.SymilcValueError, match="location"):
        shipped_module("double_mass_servo").problem(location="torque")
