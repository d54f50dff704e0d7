"""The model-free law: on a time-invariant linear plant its two experiments measure the exact gradient J^T e;
learn counts them; the trial-file path asks for them; verify's rate against a 30-iteration run."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import symilc
from symilc.experiment import experiment_files
from symilc.rates import contraction_rate

SISO = Path(__file__).with_name("siso_delay.py")


@pytest.fixture(scope="module")
def siso():
    return symilc.load_problem(SISO)


@pytest.fixture(scope="module")
def jacobian(siso):
    return symilc.linearize_trial(siso).dense()[0]        # J = dy/du of the true plant (linear: anywhere)


def _experiments(problem, law, u, y, x0):
    return [symilc.simulate(problem, ue, x0=xe).y for ue, xe in law.experiment_inputs(u, y, x0)]


def test_the_experiments_measure_the_exact_gradient_on_a_linear_plant(siso, jacobian):
    law = symilc.ModelFreeLaw(siso, step=0.7, perturbation=0.5)
    u = 0.3 * np.random.default_rng(0).standard_normal(siso.u0.shape)
    y = symilc.simulate(siso, u).y
    u_next, x0_next = law.update(u, y, siso.x0, experiments=_experiments(siso, law, u, y, siso.x0))
    e = (siso.reference_samples() - y).reshape(-1)
    gradient = (jacobian.T @ e).reshape(u.shape)           # time reversal of a Toeplitz J is its transpose
    assert np.max(np.abs(u_next - u - 0.7 * gradient)) <= 1e-8 * np.max(np.abs(gradient))
    assert np.allclose(x0_next, siso.x0)


def test_learn_counts_the_experiments_and_descends_monotonically(siso, jacobian):
    law = symilc.ModelFreeLaw(siso, step=1.0 / np.linalg.norm(jacobian, 2) ** 2)
    run = symilc.learn(siso, law, iterations=8, progress=False, keep="all")
    assert run.metadata["experiments"] == 8 + 2 * 7        # 8 trials, 7 updates with 2 experiments each
    norms = np.sqrt(np.sum(run.e ** 2, axis=(1, 2)))
    assert np.all(np.diff(norms) < 0)


def test_verify_predicts_the_rate_of_a_30_iteration_run(siso, jacobian):
    """A gradient law's rate is set by J's smallest singular values, close to 1: the check is loose for it."""
    law = symilc.ModelFreeLaw(siso, step=1.5 / np.linalg.norm(jacobian, 2) ** 2)
    verdict = symilc.verify(siso, law=law, delays=[siso.delay], confirm=0, progress=False)
    (sampled,) = verdict.results["sampled"].values()
    run = symilc.learn(siso, law, iterations=30, progress=False, keep="all")
    measured = contraction_rate(np.sqrt(np.sum(run.e ** 2, axis=(1, 2))), floor=1e-12).rate
    assert sampled.error_norm <= 1 + 1e-9 and measured == pytest.approx(sampled.rate, rel=0.1)


def test_the_trial_file_path_asks_for_the_experiments(tmp_path, siso, capsys):
    from symilc.cli import main

    law = symilc.ModelFreeLaw(siso, step=2.0)
    first = tmp_path / "t1.csv"
    symilc.write_trial(first, siso, siso.u0, siso.x0, symilc.simulate(siso, siso.u0).y)
    with pytest.raises(symilc.SymilcValueError, match="experiments"):
        symilc.next_trial(law, first, tmp_path / "t2.csv")
    paths = symilc.write_experiments(law, first, tmp_path / "t2.csv")
    assert paths == experiment_files(tmp_path / "t2.csv")
    for path in paths:                                      # the machine runs them and fills in y
        trial = symilc.read_trial(path, siso, need_y=False)
        symilc.write_trial(path, siso, trial.u, trial.x0, symilc.simulate(siso, trial.u, x0=trial.x0).y)
    nxt = symilc.next_trial(law, first, tmp_path / "t2.csv", experiments=paths)
    loop = symilc.learn(siso, law, iterations=2, progress=False, keep="all")
    assert np.allclose(nxt.u, loop.u[1], atol=1e-12)       # the same update as the simulated loop's
    for path in paths:
        path.unlink()
    argv = ["learn", str(SISO), "--law", "model-free", "--step", "2", "--measured", str(first),
            "--next", str(tmp_path / "t2.csv")]
    assert main(argv) == 0 and all(path.exists() for path in paths)   # the CLI writes the experiments to run
    assert "--experiments" in capsys.readouterr().out
    for path in paths:
        trial = symilc.read_trial(path, siso, need_y=False)
        symilc.write_trial(path, siso, trial.u, trial.x0, symilc.simulate(siso, trial.u, x0=trial.x0).y)
    assert main([*argv, "--experiments", *map(str, paths)]) == 0
    assert np.allclose(symilc.read_trial(tmp_path / "t2.csv", siso, need_y=False).u, loop.u[1], atol=1e-9)
    assert main(["learn", str(SISO), "--law", "model-free", "--iterations", "3"]) == 2   # --step is required
    assert "--step" in capsys.readouterr().err


def test_bad_input_names_the_field(siso):
    with pytest.raises(symilc.SymilcValueError, match="step"):
        symilc.ModelFreeLaw(siso, step=-1.0)
    with pytest.raises(symilc.SymilcValueError, match="perturbation"):
        symilc.ModelFreeLaw(siso, step=1.0, perturbation=0.0)
    law = symilc.ModelFreeLaw(siso, step=1.0)
    with pytest.raises(symilc.SymilcValueError, match="experiments"):
        law.update(siso.u0, np.zeros((siso.N + 1, 1)), siso.x0)
    plant = symilc.Plant(states=2, inputs=1, outputs=2, name="one input, two outputs")
    plant.set_dynamics(f=ca.vertcat(plant.x[1], -plant.x[0]), B=ca.vertcat(0, 1))
    plant.set_output(g=plant.x)
    wide = symilc.Problem(plant, reference=ca.vertcat(plant.t, 1), horizon=1.0, sample_time=0.1,
                          delay_bounds=(0.0, 0.0))
    with pytest.raises(symilc.SymilcValueError, match="inputs as outputs"):
        symilc.ModelFreeLaw(wide, step=1.0)


def test_the_loops_verify_runs_give_a_model_free_law_its_experiments(siso, jacobian):
    """verify's runs of the loop (the confirmation, the run from the declared start) update a model-free law with the
    experiments it asks for, run on the same plant: the same step as the law given them by hand."""
    from symilc.verification import _law_update

    law = symilc.ModelFreeLaw(siso, step=1.5 / np.linalg.norm(jacobian, 2) ** 2)
    trial = symilc.simulate(siso, siso.u0, x0=siso.x0, disturbances=False)
    u, x0 = _law_update(siso, law, siso.u0, trial.y, siso.x0, siso.delay)
    by_hand = law.update(siso.u0, trial.y, siso.x0, experiments=[
        symilc.simulate(siso, ue, x0=xe, disturbances=False).y for ue, xe in law.experiment_inputs(siso.u0, trial.y,
                                                                                                   siso.x0)])
    np.testing.assert_allclose(u, by_hand[0], rtol=0, atol=0)
    np.testing.assert_allclose(x0, by_hand[1], rtol=0, atol=0)
