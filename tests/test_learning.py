"""Learning laws (5)+(6), D- and P-type; the ILC loop on the simulator; the paper's headline facts."""

import sys

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.signal import butter, filtfilt

import symilc
from symilc import DTypeLaw, PaperLaw, PTypeLaw, SymilcValueError
from symilc.laws import shift_matrix
from symilc.problem import load_model_module


def first_order(x0=0.0, delay_bounds=(0.0, 0.0), horizon=2.0, sample_time=0.05):
    """x' = -x + u, y = x, y_d = sin(2t) + 0.5 t (so e(0) = -x0)."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="first order")
    plant.set_dynamics(f=-plant.x, B=1.0)
    plant.set_output(g=plant.x)
    t = plant.t
    return symilc.Problem(plant, reference=ca.sin(2 * t) + 0.5 * t, horizon=horizon, sample_time=sample_time,
                          delay_bounds=delay_bounds, delay=delay_bounds[0], x0=[x0])


# --- the laws on known sequences (no simulator) ------------------------------------------------------------
def test_dtype_update_equals_closed_form():
    p = first_order(x0=0.3)
    law = DTypeLaw(p, [[0.7]])
    rng = np.random.default_rng(1)
    u, y = rng.normal(size=(2, p.N + 1, 1))
    e = p.reference_samples() - y
    u_next, x0_next = law.update(u, y, [0.3])
    want = u.copy()
    want[:-1] += 0.7 * (e[1:] - e[:-1]) / p.sample_time
    want[-1] += 0.7 * (e[-1] - e[-2]) / p.sample_time  # past T: the last located derivative is held
    np.testing.assert_allclose(u_next, want, rtol=0, atol=1e-12)
    assert x0_next[0] == 0.3  # the classic law keeps a fixed reset


def test_faithful_scheme_at_zero_shifts_is_exactly_the_classic_dtype_law():
    p = symilc.load_problem("wellposed_example")
    p0 = p.replace(delay_bounds=(0.0, 0.0), delay=0.0)
    L = np.array([[0.3, -0.1], [0.05, 0.4]])
    paper = PaperLaw(p0, L, initial_state=False)
    classic = DTypeLaw(p0, 2 * L)
    rng = np.random.default_rng(2)
    u, y = rng.normal(size=(2, p.N + 1, 2))
    a, b = paper.update(u, y, p.x0)[0], classic.update(u, y, p.x0)[0]
    assert np.array_equal(a, b)


def test_paper_law_closed_form_with_shifts_and_initial_state():
    """(5) with the shifts located by linear interpolation between the midpoint derivatives; (6) with Itilde = I."""
    p = first_order(delay_bounds=(0.02, 0.07))
    law = PaperLaw(p, [[0.5]])
    rng = np.random.default_rng(3)
    u, y = rng.normal(size=(2, p.N + 1, 1))
    e = (p.reference_samples() - y)[:, 0]
    d = np.diff(e) / p.sample_time
    mid = p.timepts[:-1] + p.sample_time / 2
    s = p.timepts + p.sample_time / 2
    want = u[:, 0] + 0.5 * (np.interp(s + 0.02, mid, d) + np.interp(s + 0.07, mid, d))
    u_next, x0_next = law.update(u, y, [0.0])
    np.testing.assert_allclose(u_next[:, 0], want, atol=1e-10)
    assert x0_next[0] == pytest.approx(0.5 * e[0])


def test_central_differences_and_ptype():
    p = first_order()
    rng = np.random.default_rng(4)
    u, y = rng.normal(size=(2, p.N + 1, 1))
    e = (p.reference_samples() - y)[:, 0]
    central = PaperLaw(p, [[0.5]], derivative="central", initial_state=False).update(u, y, [0.0])[0][:, 0]
    np.testing.assert_allclose(central[1:-1], u[1:-1, 0] + 2 * 0.5 * (e[2:] - e[:-2]) / (2 * p.sample_time), atol=1e-10)
    ptype = PTypeLaw(p, [[0.5]]).update(u, y, [0.0])[0][:, 0]
    np.testing.assert_allclose(ptype, u[:, 0] + 0.5 * np.append(e[1:], e[-1]), atol=1e-12)


def test_update_is_affine_and_batched_and_lifted():
    p = symilc.load_problem("linear_delay")
    law = PaperLaw(p, q_filter=15.0)
    rng = np.random.default_rng(5)
    u, y = rng.normal(size=(2, 3, p.N + 1, 2))
    x0 = rng.normal(size=(3, 2))
    un, xn = law.update(u, y, x0)
    for j in range(3):
        a, b = law.update(u[j], y[j], x0[j])
        np.testing.assert_allclose(un[j], a, atol=1e-12)
        np.testing.assert_allclose(xn[j], b, atol=1e-14)
    Pu, Pe = law.lifted()
    e = p.reference_samples() - y[0]
    np.testing.assert_allclose(Pu @ u[0].ravel() + Pe @ e.ravel(), un[0].ravel(), atol=1e-10)


@pytest.mark.parametrize("kind", ["paper", "d", "p"])
def test_q_filter_wraps_every_law(kind):
    p = symilc.load_problem("linear_delay")
    q = symilc.QFilter(15.0, p.sample_time)
    rng = np.random.default_rng(6)
    u, y = rng.normal(size=(2, p.N + 1, 2))
    plain = symilc.make_law(kind, p, None).update(u, y, p.x0)[0]
    filtered = symilc.make_law(kind, p, None, q_filter=q).update(u, y, p.x0)[0]
    np.testing.assert_allclose(filtered, q(plain), atol=1e-13)


def test_shift_matrix_interpolates_and_holds():
    W = shift_matrix(4, 5, 0.25)
    v = np.array([0.0, 1.0, 4.0, 9.0])
    np.testing.assert_allclose(W @ v, [0.25, 1.75, 5.25, 9.0, 9.0])


def test_law_bad_input():
    p = first_order()
    with pytest.raises(SymilcValueError, match="^gain: "):
        PaperLaw(p, np.eye(2))
    with pytest.raises(SymilcValueError, match="^law: "):
        symilc.make_law("pid", p, [[1.0]])
    law = DTypeLaw(p, [[1.0]])
    with pytest.raises(SymilcValueError, match="^y_k: "):
        law.update(np.zeros((p.N + 1, 1)), np.zeros((p.N, 1)), [0.0])
    with pytest.raises(SymilcValueError, match="^iterations: "):
        symilc.learn(p, law, iterations=-3)
    with pytest.raises(SymilcValueError, match="^delay: "):
        symilc.learn(p, law, iterations=3, delay=0.5)


def test_law_of_another_problem_is_refused():
    p = first_order()
    law = DTypeLaw(p, [[1.0]])
    other = first_order()  # equal grid and reference, but another plant object
    with pytest.raises(SymilcValueError, match="^law: was built for another problem"):
        symilc.learn(other, law, iterations=2)
    plant, t = p.plant, p.plant.t
    for changed in (dict(reference=ca.cos(2 * t)), dict(horizon=1.0), dict(sample_time=0.025, horizon=1.0)):
        kwargs = dict(reference=p.reference, horizon=p.horizon, sample_time=p.sample_time, delay_bounds=(0.0, 0.0))
        with pytest.raises(SymilcValueError, match="^law: "):
            symilc.learn_sweep(symilc.Problem(plant, **{**kwargs, **changed}), law, iterations=2)
    # the same plant and task with another first trial (what verify's confirmation run does) is accepted
    start = symilc.Problem(plant, p.reference, p.horizon, p.sample_time, p.delay_bounds, x0=[0.3], u0=[0.1])
    run = symilc.learn(start, law, iterations=2, disturbances=False)
    assert run.x0[0, 0] == 0.3 and run.u[0, 0, 0] == 0.1


@pytest.mark.parametrize("kwargs, field, error", [
    (dict(checkpoint_every=0), "checkpoint_every", SymilcValueError),
    (dict(checkpoint_every=2.5), "checkpoint_every", SymilcValueError),
    (dict(divergence_factor=0.0), "divergence_factor", SymilcValueError),
    (dict(divergence_factor=float("inf")), "divergence_factor", SymilcValueError),
    (dict(divergence_factor="big"), "divergence_factor", symilc.SymilcTypeError),
    (dict(seed=1.5), "seed", symilc.SymilcTypeError),
    (dict(seed="0"), "seed", symilc.SymilcTypeError),
    (dict(noise=(0.1, 0.0)), "seed", SymilcValueError),
    (dict(checkpoint=__file__ + "/no/folder/run.npz"), "checkpoint", SymilcValueError),   # under a file
    (dict(checkpoint="."), "checkpoint", SymilcValueError),
    (dict(checkpoint=3), "checkpoint", symilc.SymilcTypeError),
])
def test_learn_options_checked_before_the_first_trial(kwargs, field, error, monkeypatch):
    simulate_module = sys.modules["symilc.simulation"]
    monkeypatch.setattr(simulate_module, "simulate", lambda *a, **k: pytest.fail("a trial ran"))
    monkeypatch.setattr(simulate_module, "simulate_batch", lambda *a, **k: pytest.fail("a trial ran"))
    p = first_order()
    with pytest.raises(error, match=f"^{field}: "):
        symilc.learn(p, "d", iterations=3, gain=[[1.0]], **kwargs)
    sweep = {("seeds" if k == "seed" else k): ([v] if k == "seed" else v) for k, v in kwargs.items()}
    with pytest.raises(error, match=f"^{'seeds' if field == 'seed' else field}: "):
        symilc.learn_sweep(p, "d", iterations=3, gain=[[1.0]], delays=[0.0], **sweep)


@pytest.mark.parametrize("call", [symilc.learn, symilc.learn_sweep])
def test_learn_needs_a_problem(call):
    with pytest.raises(symilc.SymilcTypeError, match="^problem: is a NoneType; "):
        call(None, "paper", iterations=3)


# --- the loop on the simulator -------------------------------------------------------------------------------
def test_arimoto_dtype_drives_first_order_error_to_machine_level():
    p = first_order()
    result = symilc.learn(p, DTypeLaw(p, [[1.0]]), iterations=40, disturbances=False)
    assert result.success, result.message
    assert result.error_sup[0] > 1.0
    assert result.error_sup[-1] < 1e-12, result.error_sup[-5:]


def lifted_io(A, Ad, B, C, tau, dT, N, h):
    """vec(y) = G vec(u) (x0 = 0): exact ZOH discretisation of x' = A x + Ad x(t - tau) + B u, y = C x.

    Method of steps on a fine grid h that divides dT and tau: on fine step j the chain
    z_p(s) = x((j - p d) h + s), p = 0..q (d = tau / h, q = j // d), obeys z_p' = A z_p + Ad z_{p+1} + B u
    with z_{q+1} in the zero history, a linear ODE with constant input whose flow is one expm.
    """
    n, m = B.shape
    s, d = int(round(dT / h)), int(round(tau / h))
    assert abs(s * h - dT) < 1e-12 and abs(d * h - tau) < 1e-12
    cols = (N + 1) * m
    X = np.zeros((N * s + 1, n, cols))
    Us = np.eye(cols).reshape(N + 1, m, cols)  # the input of sample i for every unit-input column
    flows = {}
    for j in range(N * s):
        q = j // d
        if q not in flows:
            na, ma = n * (q + 1), m * (q + 1)
            Mx = np.zeros((na + ma, na + ma))
            for k in range(q + 1):
                Mx[k * n:(k + 1) * n, k * n:(k + 1) * n] = A
                if k < q:
                    Mx[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] = Ad
                Mx[k * n:(k + 1) * n, na + k * m:na + (k + 1) * m] = B
            E = expm(Mx * h)
            flows[q] = (E[:n, :na].reshape(n, q + 1, n), E[:n, na:].reshape(n, q + 1, m))
        Ex, Eu = flows[q]
        back = j - d * np.arange(q + 1)
        X[j + 1] = np.einsum("apb,pbc->ac", Ex, X[back]) + np.einsum("apb,pbc->ac", Eu, Us[back // s])
    return np.einsum("rn,inc->irc", C, X[::s]).reshape((N + 1) * C.shape[0], cols)


def independent_law(L, B, taus, N, dT, cutoff=None):
    """(Q_lift, Gamma_lift) of law (5) written from its definition with np.interp and scipy's filtfilt."""
    tp = np.arange(N + 1) * dT
    mid = tp[:-1] + dT / 2
    D = np.zeros((N + 1, N + 1))
    for col in range(N + 1):
        e = np.zeros(N + 1)
        e[col] = 1.0
        D[:, col] = sum(np.interp(tp + dT / 2 + tau, mid, np.diff(e) / dT) for tau in taus)
    Q = np.eye(N + 1)
    if cutoff is not None:
        b, a = butter(4, cutoff * dT / np.pi)
        Q = filtfilt(b, a, np.eye(N + 1), axis=0, padtype="odd", padlen=min(N, int(np.ceil(50 / (cutoff * dT)))))
    return np.kron(Q, np.eye(B.shape[1])), np.kron(D, np.linalg.solve(B.T @ B, B.T @ L))


@pytest.fixture(scope="module")
def linear_lifted():
    lin = load_model_module("linear_delay")
    p = symilc.load_problem("linear_delay")
    return p, lin, lifted_io(lin.A, lin.A_D, lin.B, lin.C, p.delay, p.sample_time, p.N, 0.001)


@pytest.mark.parametrize("cutoff", [20.0, None])
def test_linear_delay_contraction_matches_independent_lifted_spectral_radius(linear_lifted, cutoff):
    p, lin, G = linear_lifted
    Qb, Gam = independent_law(0.5 * np.eye(2), lin.B, p.delay_bounds, p.N, p.sample_time, cutoff)
    Tu = Qb @ (np.eye(G.shape[1]) - Gam @ G)  # u_{k+1} - u* = Tu (u_k - u*); e differences follow through G
    rho = max(abs(np.linalg.eigvals(Tu)))
    M = np.linalg.matrix_power(Tu, 200)
    gelfand = (np.linalg.norm(M @ M, 2) / np.linalg.norm(M, 2)) ** (1 / 200)
    assert gelfand == pytest.approx(rho, rel=0.01)  # the eigenvalues are trustworthy here
    law = PaperLaw(p, q_filter=cutoff)
    if cutoff is not None:
        result = symilc.learn(p, law, iterations=61, disturbances=False)
        d = result.error_change  # ||e_{k+1} - e_k||: e_k -> e_inf != 0 under Q
        measured = (d[59] / d[19]) ** (1 / 40)
        assert rho < 1
    else:
        result = symilc.learn(p, law, iterations=300, disturbances=False, divergence_factor=1e300, keep=range(1, 31))
        measured = (result.error_rms[-1] / result.error_rms[99]) ** (1 / 200)  # complex pairs beat: a long window
        assert rho > 1 and not result.success and "NOT converged" in result.message
        # the independent map predicts the simulated errors themselves, trial by trial
        Te = np.eye(G.shape[0]) - G @ Gam
        e = result.e[0].ravel()
        for k in range(1, 30):
            e = Te @ e
            np.testing.assert_allclose(result.e[k].ravel(), e, atol=1e-5 * np.max(np.abs(e)))
    assert measured == pytest.approx(rho, rel=0.05)


def test_faithful_radius_rises_as_dt_shrinks_and_central_differences_hide_half_a_sample():
    """On the independent exact map of the linear plant (u_N, which moves no output, left out): the faithful
    (forward-difference) scheme's radius is above 1 and grows as dT shrinks, central differences fall below 1
    at dT = 0.05 only (half a sample of anticipation hidden by the stencil), the classic D-type law is far below 1."""
    lin = load_model_module("linear_delay")
    radius = {}
    for dT, h in ((0.05, 0.001), (0.025, 0.001)):
        p = lin.problem(sample_time=dT)
        G = lifted_io(lin.A, lin.A_D, lin.B, lin.C, p.delay, dT, p.N, h)
        keep = np.arange(p.N * 2)
        for name, law in (("forward", PaperLaw(p, initial_state=False)),
                          ("central", PaperLaw(p, derivative="central", initial_state=False)),
                          ("classic", DTypeLaw(p, np.eye(2)))):
            Pu, Pe = law.lifted()
            radius[name, dT] = max(abs(np.linalg.eigvals((Pu - Pe @ G)[np.ix_(keep, keep)])))
    assert 1 < radius["forward", 0.05] < radius["forward", 0.025]             # 1.25 -> 1.35
    assert radius["central", 0.05] < 1 < radius["central", 0.025]            # 0.96: an artefact, gone at dT/2
    assert radius["central", 0.025] < radius["forward", 0.025]
    assert radius["classic", 0.05] < 0.2 and radius["classic", 0.025] < 0.2  # no anticipation, no trouble


# --- the well-posed model: the headline facts (short, batched versions; the full grid is `symilc reproduce`) --
@pytest.fixture(scope="module")
def wellposed():
    from symilc.reproduce import SIM_BOUNDS, rho_along_xd
    base = symilc.load_problem("wellposed_example")
    gains = {}
    for bounds in ((0.02, 0.05), (0.05, 0.08)):  # the constant L of smallest sup rho of (7) along x_d
        design = symilc.synthesize(base.replace(delay_bounds=bounds, delay=None), structure="constant",
                                   scenarios="nominal")
        gains[bounds] = design.gain
        assert np.max(rho_along_xd(base, gains[bounds], bounds)) < 1  # (7) holds
    return base.replace(delay_bounds=SIM_BOUNDS, delay=0.05), gains


@pytest.mark.parametrize("bounds", [(0.02, 0.05), (0.05, 0.08)])
@pytest.mark.parametrize("disturbances", [False, True])
def test_wellposed_with_q_converges_below_1e3_within_300_iterations(wellposed, bounds, disturbances):
    p, gains = wellposed
    law = PaperLaw(p, gains[bounds], q_filter=10.0, delay_bounds=bounds)
    sweep = symilc.learn_sweep(p, law, iterations=150, delays=[bounds[0], sum(bounds) / 2, bounds[1]],
                               disturbances=disturbances)
    for run in sweep.runs:
        assert run.success, run.message
        assert run.error_sup[0] == pytest.approx(1.67, abs=0.02)
        assert run.error_sup[-1] < 1e-3, (run.delay, run.message)
        assert run.iterations_to(1e-3) <= 150


def test_wellposed_bounded_under_disturbances_that_change_every_trial(wellposed):
    p, gains = wellposed
    law = PaperLaw(p, gains[0.02, 0.05], q_filter=10.0, delay_bounds=(0.02, 0.05))
    sweep = symilc.learn_sweep(p, law, iterations=200, delays=[0.035], seeds=[1, 2], noise=(0.05, 0.01), keep=[1, 2, 3])
    for run in sweep.runs:
        sup = run.error_sup
        assert run.success and np.all(np.isfinite(sup))
        assert np.max(sup[100:]) < 0.5 * sup[0]        # bounded well below the first error
        assert np.mean(sup[150:]) < 1.5 * np.mean(sup[50:100])  # and not drifting upward
        assert np.min(sup) > 1e-3                       # fresh noise cannot be learned away
    assert not np.array_equal(sweep.runs[0].e, sweep.runs[1].e)  # the seeds differ
    again = symilc.learn(p, law, iterations=3, delay=0.035, seed=1, noise=(0.05, 0.01), keep="all")
    np.testing.assert_array_equal(again.e, sweep.runs[0].e[:3])  # and are reproducible


def test_wellposed_without_q_diverges_and_says_so(wellposed):
    p, gains = wellposed
    gain = gains[0.02, 0.05]
    run = symilc.learn(p, PaperLaw(p, gain, delay_bounds=(0.02, 0.05)), iterations=120, delay=0.035,
                       disturbances=False)
    assert not run.success
    assert run.message.startswith("diverged at iteration ")
    assert run.iterations < 120
    from symilc.reproduce import rho_along_xd
    assert np.max(rho_along_xd(p, gain, (0.02, 0.05))) < 0.3  # although (7) holds with margin


def test_stable_variant_diverges():
    """The law diverges on the stable variant although (7) holds along x_d with the model's gain."""
    from symilc.reproduce import rho_along_xd
    p = symilc.load_problem("stable_variant")
    rho = rho_along_xd(p, None)
    assert np.max(rho) < 0.9
    run = symilc.learn(p, "paper", iterations=300, disturbances=False)
    assert not run.success, run.message
    assert "NOT converged" in run.message or run.message.startswith("diverged")
    assert run.error_sup[-1] > 10 * run.error_sup[0]


# --- results: norms, save/load, CLI -----------------------------------------------------------------------
def test_result_norms_save_load_and_plot(tmp_path):
    p = first_order(x0=0.2)
    result = symilc.learn(p, PaperLaw(p, [[0.8]]), iterations=5, disturbances=False, keep="all")
    e = result.e
    np.testing.assert_allclose(result.error_sup, np.abs(e).max(axis=(1, 2)))
    np.testing.assert_allclose(result.error_rms, np.sqrt((e ** 2).mean(axis=(1, 2))))
    np.testing.assert_allclose(result.lambda_norm(0.0), result.error_sup)
    assert np.all(result.lambda_norm(5.0) <= result.error_sup)
    assert result.x0[1, 0] == pytest.approx(0.2 + 0.8 * e[0, 0, 0])  # law (6) with Itilde = 1
    path = result.save(tmp_path / "run.npz")
    back = symilc.ILCResult.load(path)
    np.testing.assert_array_equal(back.e, result.e)
    np.testing.assert_array_equal(back.u, result.u)
    assert (back.success, back.message, back.delay) == (result.success, result.message, result.delay)
    assert back.metadata["law"]["kind"] == "paper"
    assert result.plot() is not None


def test_cli_learn_json(capsys):
    import json

    from symilc.cli import main
    assert main(["learn", "linear_delay", "--iterations", "20", "--q-filter", "20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["error_sup"]) == 20 and out["success"] is True and "ran 20 iterations" in out["message"]
    assert main(["learn", "linear_delay", "--iterations", "-1"]) == 2
    assert "iterations: " in capsys.readouterr().err
    assert main(["learn", "linear_delay", "--delay", "0.5"]) == 2
    assert "delay: " in capsys.readouterr().err


def test_a_failing_trial_stops_the_run_and_names_the_iteration(tmp_path):
    p = first_order()
    p = p.replace(plant=p.plant.replace(state_bound=5.0))
    law = PTypeLaw(p, [[-20.0]])  # the wrong sign: the input grows every trial until x leaves |x| <= 5
    run = symilc.learn(p, law, iterations=50, disturbances=False, checkpoint=tmp_path / "ck.npz", checkpoint_every=1)
    assert not run.success
    assert run.message.startswith(f"diverged at iteration {run.iterations + 1}: ")
    back = symilc.ILCResult.load(tmp_path / "ck.npz")  # the checkpoint holds every completed trial
    assert back.iterations == run.iterations and back.message == run.message


def test_cli_learn_noise_uses_seed_zero_by_default(capsys):
    import json

    from symilc.cli import main
    argv = ["learn", "linear_delay", "--iterations", "3", "--noise", "0.01", "0.01", "--json"]
    # exit 1: three trials do not reach the default tol = 1e-3 (the model's law diverges slowly on this plant:
    # radius > 1 in the independent lifted test above)
    assert main(argv) == 1
    first = json.loads(capsys.readouterr().out)
    assert first["success"] is False and "NOT met" in first["message"] and first["seed"] == 0
    assert main(argv + ["--seed", "0"]) == 1
    assert json.loads(capsys.readouterr().out)["error_sup"] == first["error_sup"]
    assert main(argv + ["--seed", "1"]) == 1
    assert json.loads(capsys.readouterr().out)["error_sup"] != first["error_sup"]  # the seed is used


def test_a_run_that_ends_above_its_first_error_is_no_success():
    from symilc.learning import _verdict
    ok, message = _verdict(np.array([1.62, 1.64, 1.66]))
    assert not ok and "the last error is not below the first" in message
    ok, message = _verdict(np.array([1.0, 5.0, 0.5]))          # a transient peak, then below the first
    assert ok
    ok, message = _verdict(np.array([1.0, 0.01, 2.0]))         # far above its smallest: growing
    assert not ok and "growing" in message


@pytest.mark.parametrize("kind, options", [("paper", {"q_filter": 15.0}), ("paper", {"derivative": "central"}),
                                           ("d", {}), ("p", {"q_filter": 15.0, "initial_state": True})])
def test_linear_update_is_the_jacobian_and_its_transpose_the_adjoint(kind, options):
    """J v = update(z + v) - update(z) (the law is affine); <J v, w> = <v, J^T w> for random v, w."""
    p = symilc.load_problem("linear_delay")
    law = symilc.make_law(kind, p, None, **options)
    rng = np.random.default_rng(7)
    u, y, du, dy = rng.normal(size=(4, p.N + 1, 2))
    x0, dx0, wx0 = rng.normal(size=(3, 2))
    wu = rng.normal(size=(p.N + 1, 2))
    base, moved = law.update(u, y, x0), law.update(u + du, y + dy, x0 + dx0)
    ju, jx = law.linear_update(du, dy, dx0)
    np.testing.assert_allclose(ju, moved[0] - base[0], atol=1e-9)
    np.testing.assert_allclose(jx, moved[1] - base[1], atol=1e-12)
    gu, gy, gx = law.linear_update_transpose(wu, wx0)
    lhs = np.sum(ju * wu) + np.sum(jx * wx0)
    rhs = np.sum(du * gu) + np.sum(dy * gy) + np.sum(dx0 * gx)
    assert lhs == pytest.approx(rhs, rel=1e-12)
    batch = law.linear_update_transpose(np.stack([wu, 2 * wu]), np.stack([wx0, 2 * wx0]))
    np.testing.assert_allclose(batch[1][1], 2 * gy, atol=1e-12)


def test_keep_stores_the_chosen_trials_and_the_norms_of_every_trial(tmp_path):
    p = symilc.load_problem("linear_delay")
    law = PaperLaw(p)   # no Q: the error first grows, so the worst trial is neither the first nor the last
    full = symilc.learn(p, law, iterations=12, disturbances=False, keep="all", divergence_factor=1e300)
    e, u = full.e, full.u
    np.testing.assert_allclose(full.error_change, np.sqrt(np.sum(np.diff(e, axis=0) ** 2, axis=(1, 2))))
    np.testing.assert_allclose(full.input_change, np.max(np.abs(np.diff(u, axis=0)), axis=(1, 2)))
    worst = int(np.argmax(full.error_sup))
    for keep, want in (("summary", sorted({0, worst, 11})), ("last", [11]), ([2, 5], [1, 4])):
        run = symilc.learn(p, law, iterations=12, disturbances=False, keep=keep, divergence_factor=1e300)
        assert run.kept.tolist() == want and run.e.shape == (len(want), p.N + 1, 2)
        for name in ("error_sup", "error_rms", "error_change", "input_change"):
            np.testing.assert_array_equal(getattr(run, name), getattr(full, name))
        np.testing.assert_array_equal(run.x0, full.x0)
        for k in want:
            for a, b in zip(run.trial(k + 1), (u[k], full.y[k], e[k]), strict=True):
                np.testing.assert_array_equal(a, b)
    with pytest.raises(SymilcValueError, match="^k: iteration 3 was not kept"):
        run.trial(3)
    with pytest.raises(SymilcValueError, match="^lambda_norm: "):
        run.lambda_norm(1.0)
    back = symilc.ILCResult.load(run.save(tmp_path / "kept.npz"))
    assert back.kept.tolist() == run.kept.tolist() and back.iterations == 12
    np.testing.assert_array_equal(back.error_change, run.error_change)


@pytest.mark.parametrize("keep", ["some", [0], [1.5], [13], 3, [True]])
def test_bad_keep_is_refused_before_the_first_trial(keep, monkeypatch):
    monkeypatch.setattr(sys.modules["symilc.simulation"], "simulate", lambda *a, **k: pytest.fail("a trial ran"))
    p = first_order()
    with pytest.raises(SymilcValueError, match="^keep: "):
        symilc.learn(p, "d", iterations=12, gain=[[1.0]], keep=keep)


def test_decimated_keeps_the_envelope_and_a_bounded_size():
    from symilc.results import PLOT_POINTS, decimated
    t = np.linspace(0.0, 100.0, 100_001)
    v = np.sin(3 * t) + (t > 60.0013) * 5.0          # a spike-like step between buckets survives
    v[77_777] = -9.0
    td, vd = decimated(t, v)
    assert td.size <= 2 * PLOT_POINTS + 2 and np.all(np.diff(td) > 0)
    assert vd.max() == v.max() and vd.min() == v.min() and td[0] == t[0] and td[-1] == t[-1]
    small = np.arange(50.0)
    assert decimated(small, small)[1] is small        # short trials are drawn as they are


def test_long_trials_give_freed_heap_pages_back_without_changing_the_run(monkeypatch):
    """Above TRIM_BYTES the loop calls the trimmer once per iteration (glibc's malloc_trim, else a no-op);
    the run is the same bit for bit."""
    from symilc import learning
    p = first_order()
    plain = symilc.learn(p, "d", iterations=5, gain=[[1.0]])
    calls = []
    real = learning._heap_trimmer(learning.TRIM_BYTES)
    monkeypatch.setattr(learning, "_heap_trimmer", lambda size: (lambda: calls.append(real())))
    trimmed = symilc.learn(p, "d", iterations=5, gain=[[1.0]])
    assert len(calls) == 5
    np.testing.assert_array_equal(trimmed.error_sup, plain.error_sup)
    np.testing.assert_array_equal(trimmed.u, plain.u)


def test_a_sweep_over_plants_runs_each_parameter_row_as_its_own_plant(tmp_path):
    """uncertain_gain, x' = -x + 0.3 x(t - tau) + b u with x(0) = 0, u_1 = 0: the first trials are 0 for every b,
    so u_2 (from e_1 and the nominal B_L) is the same and y_2 is linear in b: y_2(b = 2.5) = 5 y_2(b = 0.5)."""
    p = symilc.load_problem("uncertain_gain")
    rows = np.array([[0.5], [2.5]])
    seeds = [np.random.SeedSequence(3, spawn_key=(j,)) for j in range(2)]
    sweep = symilc.learn_sweep(p, "paper", iterations=2, delays=[0.04, 0.04], seeds=seeds, params=rows,
                               disturbances=False, keep="all", build="fixed")
    low, high = sweep.runs
    np.testing.assert_array_equal(low.u, high.u)
    assert np.abs(low.y[1]).max() > 0.01
    np.testing.assert_allclose(high.y[1], 5.0 * low.y[1], rtol=1e-12, atol=1e-15)
    assert low.metadata["seed"] == [3, 0] and "seed [3, 1]" in sweep.message
    symilc.ILCResult.load(high.save(tmp_path / "high.npz"))   # the SeedSequence is recorded as JSON holds it
    for bad in (np.ones((3, 1)), [np.nan], np.ones(2)):
        with pytest.raises(SymilcValueError, match="^params: "):
            symilc.learn_sweep(p, "paper", iterations=2, delays=[0.04, 0.04], params=bad)
    with pytest.raises(SymilcValueError, match="^build: "):
        symilc.learn_sweep(p, "paper", iterations=2, build="fast")
