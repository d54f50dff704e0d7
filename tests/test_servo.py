"""The double-mass servo against IterativeLearningControl2.jl's test suite (test/runtests.jl), built from
python-control with the reference as a held known input.

The peer discretizes the continuous closed loop with a zero-order hold (c2d) and lifts it with its Markov
parameters (a lower-triangular Toeplitz matrix, y_0 = 0 with x(0) = 0); symilc integrates the same continuous
closed loop with the reference and the learned input held between samples, which is the same map up to RK4's
error. Its OptimizationILC(rho, lambda) is symilc's NormOptimalLaw with S = rho (input) and R = lambda (change),
Qe = 1, x(0) fixed; its GradientILC(beta) is GradientLaw(beta=beta); ||E|| is the 2-norm of all samples of the
last trial's error, the law designed on the model (Jl = 1) and run on the "actual" plant (Jl = 1.5).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import symilc
from symilc.cli import main

pytest.importorskip("control")


@pytest.fixture(scope="module")
def servo():
    return symilc.load_problem("double_mass_servo")


def _last_error_norm(problem, law, iterations, load):
    run = symilc.learn_sweep(problem, law, iterations=iterations, params=[load], disturbances=False, progress=False,
                             keep="last").runs[0]
    assert run.iterations == iterations
    return float(np.linalg.norm(np.asarray(run.e)[-1]))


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
