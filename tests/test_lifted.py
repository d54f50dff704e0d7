"""Lifted-map spectra on matrices whose eigenvalues are known in closed form."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from symilc.errors import SymilcValueError
from symilc.lifted import (
    analyze,
    block_structure,
    causal_eigenvalues,
    compose_trial_map,
    first_contractive_power,
    gelfand_estimate,
    law_jacobians,
)

MODELS = Path(__file__).resolve().parents[1] / "models"


def lifted_dtype(A, B, C, Gam, N):
    """u_{k+1}[i] = u_k[i] + Gam e_k[i+1] for x[i+1] = A x[i] + B u[i], y = C x: M = I - Gam G (G causal)."""
    m = B.shape[1]
    G = np.zeros((N * m, N * m))
    for i in range(N):
        for j in range(i + 1):
            G[i * m:(i + 1) * m, j * m:(j + 1) * m] = C @ np.linalg.matrix_power(A, i - j) @ B
    return np.eye(N * m) - np.kron(np.eye(N), Gam) @ G


A = np.array([[0.9, 0.3], [-0.2, 0.8]])
B = 0.1 * np.array([[1, 0.4], [0.5, 1]])
C = np.array([[1, 0.2], [0.1, 1]])
GAM = np.array([[3.0, 1], [-1, 4.0]])


def test_dtype_radius_is_exact_where_lapack_is_not():
    M = lifted_dtype(A, B, C, GAM, 60)
    exact = max(abs(np.linalg.eigvals(np.eye(2) - GAM @ C @ B)))
    result = analyze(M, lapack=True)
    assert result.radius_source == "diagonal blocks" and max(result.block_sizes) == 2
    assert result.spectral_radius == pytest.approx(exact, abs=1e-12)
    assert abs(result.lapack_radius - exact) > 0.03        # LAPACK on the defective whole is off
    assert result.gelfand == pytest.approx(exact, rel=0.03)
    k = result.first_k
    assert k is not None and np.linalg.norm(np.linalg.matrix_power(M, k), 2) < 1
    assert np.linalg.norm(np.linalg.matrix_power(M, k - 1), 2) >= 1
    assert result.norm > 1 and not result.monotone and result.converges
    from symilc.lifted import contractive_power_of_two
    k2 = contractive_power_of_two(M)
    assert k2 >= k and k2 & (k2 - 1) == 0 and np.linalg.norm(np.linalg.matrix_power(M, k2), 2) < 1
    assert contractive_power_of_two(1.01 * np.eye(3), kmax=64) is None


def test_jordan_block_and_nilpotent():
    J = 0.947 * np.eye(60) + 0.5 * np.diag(np.ones(59), -1)
    assert max(abs(causal_eigenvalues(J))) == pytest.approx(0.947, abs=1e-14)
    assert gelfand_estimate(J)[0] == pytest.approx(0.947, rel=0.02)
    assert gelfand_estimate(np.diag(np.ones(5), -1))[0] == 0.0
    assert first_contractive_power(0.5 * np.eye(3)) == 1
    assert first_contractive_power(1.01 * np.eye(3), kmax=50) is None


def test_block_structure_of_a_shifted_map():
    M = np.tril(np.ones((6, 6)))
    M[1, 3] = 0.2           # couples indices 1..3 into one block
    assert block_structure(M) == [(0, 1), (1, 4), (4, 5), (5, 6)]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_block_eigenvalues_match_a_similar_normal_form(seed):
    rng = np.random.default_rng(seed)
    blocks = [rng.normal(size=(2, 2)) for _ in range(5)]
    M = np.zeros((10, 10))
    for i, D in enumerate(blocks):
        M[2 * i:2 * i + 2, 2 * i:2 * i + 2] = D
        M[2 * i + 2:, 2 * i:2 * i + 2] = rng.normal(size=(10 - 2 * i - 2, 2))
    expected = np.sort_complex(np.concatenate([np.linalg.eigvals(D) for D in blocks]))
    assert np.allclose(np.sort_complex(causal_eigenvalues(M)), expected, atol=1e-12)


class AffineLaw:
    def __init__(self, rng, N, m, r, n):
        self.P = {k: rng.normal(size=s) for k, s in {"uu": (N * m, N * m), "uy": (N * m, N * r),
                                                      "ux": (N * m, n), "xy": (n, N * r), "xx": (n, n)}.items()}
        self.c = rng.normal(size=N * m)
        self.shape = (N, m)

    def update(self, u, y, x0):
        P = self.P
        un = P["uu"] @ u.ravel() + P["uy"] @ y.ravel() + P["ux"] @ x0 + self.c
        return un.reshape(self.shape), P["xx"] @ x0 + P["xy"] @ y.ravel()


def test_law_jacobians_and_composition():
    rng = np.random.default_rng(1)
    N, m, r, n = 4, 2, 2, 3
    law = AffineLaw(rng, N, m, r, n)
    jac = law_jacobians(law, rng.normal(size=(N, m)), rng.normal(size=(N, r)), rng.normal(size=n))
    assert np.allclose(jac["u_u"], law.P["uu"]) and np.allclose(jac["x0_y"], law.P["xy"])
    assert np.allclose(jac["x0_u"], 0)
    Gu, Gx = rng.normal(size=(N * r, N * m)), rng.normal(size=(N * r, n))
    M = compose_trial_map(jac, Gu, Gx)
    assert M.shape == (n + N * m, n + N * m)
    assert np.allclose(M[n:, n:], law.P["uu"] + law.P["uy"] @ Gu)
    assert np.allclose(M[:n, :n], law.P["xx"] + law.P["xy"] @ Gx)


def test_bad_input():
    with pytest.raises(SymilcValueError, match="^M: "):
        analyze(np.ones((2, 3)))


class DType:
    """An independent test law: u_{k+1}[i] = u_k[i] + Gam (e[i+1] - e[i]) / dT (e[N+1] := e[N]), fixed reset."""

    kind = "d"

    def __init__(self, problem, Gam):
        self.yd, self.Gam, self.dT = problem.reference_samples(), np.asarray(Gam), problem.sample_time

    def update(self, u, y, x0):
        e = self.yd - y
        de = np.diff(e, axis=-2, append=e[..., -1:, :]) / self.dT
        return u + de @ self.Gam.T, x0


def no_delay_problem():
    import casadi as ca

    import symilc
    A = np.array([[-1.0, 0.4], [-0.3, -2.0]])
    B = np.array([[1.0, 0.2], [0.0, 1.0]])
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="linear, no delay coupling")
    plant.set_dynamics(f=ca.DM(A) @ plant.x + 0 * plant.x_tau, B=ca.DM(B))
    plant.set_output(g=plant.x)
    t = plant.t
    x_d = 0.5 * ca.vertcat(ca.sin(t), 1 - ca.cos(t))
    problem = symilc.Problem(plant, reference=x_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                             desired_state=x_d, x0=[0, 0])
    return problem, A, B


def test_sampled_map_of_an_independent_dtype_law():
    from scipy.linalg import expm

    from symilc.desired import desired_trajectory
    from symilc.lifted import sampled_map
    problem, A, B = no_delay_problem()
    Gam = np.array([[0.6, 0.1], [0.0, 0.8]])
    dT = problem.sample_time
    Phi = np.linalg.solve(A, expm(A * dT) - np.eye(2)) @ B          # exact ZOH: dy[i+1]/du[i]
    exact = max(abs(np.linalg.eigvals(np.eye(2) - Gam @ Phi / dT)))
    d = desired_trajectory(problem, timepts=problem.timepts)
    sm = sampled_map(problem, DType(problem, Gam), 0.035, d)
    assert sm.full.radius_source == "diagonal blocks"
    assert sm.full.spectral_radius == pytest.approx(exact, abs=1e-6)
    assert sm.left_out(2, 2) == ["x0[0]", "x0[1]", "u[20][0]", "u[20][1]"]   # fixed reset; u[N] never acts
    assert sm.x0_analysis is None and sm.full.converges


def delay_reference(A, Ad, B, C, x0_dim, N, m, dT, tau, T):
    """y(t_i) = Gx x0 + Gu vec(u) for x' = A x + Ad x(t - tau) + B u, constant history x(0), zero-order hold:
    the method of steps with matrix exponentials, written independently of symilc's simulator.

    On segment j, s in [0, tau]: X_j(s) = x(j tau + s), X_j' = A X_j + Ad X_{j-1} + B u(j tau + s) (X_{-1} = x0).
    All segments 0..j are integrated together from their known starts, the constants c = (x0, vec u) riding
    along; between breakpoints (input jumps i dT - k tau, output times) one expm of [[A_big, E], [0, 0]]."""
    from scipy.linalg import expm
    n = x0_dim
    nc = n + (N + 1) * m
    rows = np.zeros(((N + 1) * C.shape[0], nc))
    starts = [np.hstack([np.eye(n), np.zeros((n, nc - n))])]       # X_0(0) = x0, as a map from c
    segments = int(np.ceil(T / tau - 1e-12))
    for j in range(segments):
        size = (j + 1) * n
        length = min(tau, T - j * tau)
        outs = [i for i in range(N + 1) if j * tau - 1e-12 <= i * dT < (j + 1) * tau - 1e-12
                or (j == segments - 1 and i == N)]
        cuts = {0.0, length} | {i * dT - k * tau for k in range(j + 1) for i in range(N + 1)
                                if 0 < i * dT - k * tau < length}
        cuts |= {i * dT - j * tau for i in outs}
        cuts = sorted(c for c in cuts if -1e-12 <= c <= length + 1e-12)
        W = np.vstack(starts)                                        # (size, nc)
        Abig = np.kron(np.eye(j + 1), A) + np.kron(np.eye(j + 1, k=-1), Ad)
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            for i in outs:
                if abs(i * dT - j * tau - a) < 1e-12:
                    rows[i * C.shape[0]:(i + 1) * C.shape[0]] = C @ W[j * n:]
            E = np.zeros((size, nc))
            E[:n, :n] = Ad                                           # the history x(t) = x0, t < 0
            mid = 0.5 * (a + b)
            for k in range(j + 1):
                sample = min(int(np.floor((k * tau + mid) / dT)), N)
                E[k * n:(k + 1) * n, n + sample * m:n + (sample + 1) * m] = B
            H = np.zeros((size + nc, size + nc))
            H[:size, :size], H[:size, size:] = Abig, E
            W = (expm(H * (b - a)) @ np.vstack([W, np.eye(nc)]))[:size]
        for i in outs:
            if abs(i * dT - j * tau - length) < 1e-12:
                rows[i * C.shape[0]:(i + 1) * C.shape[0]] = C @ W[j * n:]
        starts = [starts[0]] + [W[k * n:(k + 1) * n] for k in range(j + 1)]
    return rows[:, :n], rows[:, n:]


def test_sampled_map_with_a_delay_against_an_expm_reference():
    """The linear delay plant at tau = 0.037 (not a multiple of dT = 0.05) and a = 1.2: the sampled map of the
    paper's law equals the lifted map built from the law's own lifted matrices and an expm reference to 1e-8."""
    import importlib.util

    from symilc.desired import desired_trajectory, resample
    from symilc.laws import make_law
    from symilc.lifted import sampled_map
    spec = importlib.util.spec_from_file_location("linear_delay", MODELS / "linear_delay.py")
    lin = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lin)
    problem = lin.problem(horizon=0.3, delay=0.037)
    N, m, n, dT, tau = problem.N, 2, 2, problem.sample_time, 0.037
    Gx, Gu = delay_reference(lin.A, 1.2 * lin.A_D, lin.B, lin.C, n, N, m, dT, tau, problem.horizon)
    law = make_law("paper", problem, 0.5 * np.eye(2))
    P_u, P_e = law.lifted()
    K0 = law.x0_gain
    ref = np.block([[np.eye(n) - K0 @ Gx[:2], -K0 @ Gu[:2]], [-P_e @ Gx, P_u - P_e @ Gu]])
    d = desired_trajectory(problem)
    sm = sampled_map(problem, law, tau, resample(problem, d, problem.timepts, tau, params=[1.2]), params=[1.2])
    assert np.max(np.abs(sm.matrix - ref)) < 1e-8
    Gx2, Gu2 = delay_reference(lin.A, 1.2 * lin.A_D, lin.B, lin.C, n, N, m, dT, 0.047, problem.horizon)
    assert np.max(np.abs(Gu2 - Gu)) > 1e-5 and np.max(np.abs(Gx2 - Gx)) > 1e-4   # the delay is resolved, not moot


def test_neutral_modes_of_small_maps():
    from symilc.lifted import NeutralModes, neutral_modes
    G = np.array([[1.0, 0.0, 0.0]])
    semisimple = np.diag([1.0, 1.0, 0.5])                       # e sees only the first coordinate
    nm = neutral_modes(semisimple, np.array([[0.0, 0.0, 1.0]]))
    assert isinstance(nm, NeutralModes) and nm.geometric == 2 and nm.semisimple and not nm.visible
    assert nm.kind == "fixed-point family" and nm.rest.spectral_radius == pytest.approx(0.5)
    assert neutral_modes(semisimple, G).visible
    jordan = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.5]])
    assert neutral_modes(jordan, G).kind == "jordan"
    assert neutral_modes(semisimple, G, offset=np.array([1e-3, 0.0, 0.0])).kind == "drift"
    assert neutral_modes(0.5 * np.eye(3), G) is None


def test_conditioned_radius_proves_a_normal_block_and_refuses_a_jordan_block():
    """LAPACK's radius of a large block stands only where its eigenvalues' condition numbers prove it: a block
    similar to a diagonal one by a well-conditioned basis gives its exact radius; a Jordan block (eigenvalues that
    rounding moves by eps^(1/20)) is refused, and analyze falls back to the Gelfand estimate."""
    from symilc.lifted import conditioned_radius

    rng = np.random.default_rng(5)
    S = np.eye(30) + 0.1 * rng.standard_normal((30, 30))
    D = np.diag(np.linspace(0.1, 0.9, 30))
    M = S @ D @ np.linalg.inv(S)
    radius, bound = conditioned_radius(M, 1e-8)
    assert radius == pytest.approx(0.9, abs=1e-12) and bound < 1e-12
    J = 0.9 * np.eye(20) + np.eye(20, k=1)
    assert conditioned_radius(J, 1e-8) is None
    assert analyze(J, certify=False).radius.method == "gelfand"
    assert analyze(M, certify=False).radius.method == "diagonal blocks"


# --- the certificate's margin: a bound must clear 1 by the computed map's own error ------------------------------


def _scaled_rotation(size: int, rate: float, seed: int = 0) -> np.ndarray:
    """rate x an orthogonal matrix: normal, so ||M^k||_2 = rate^k and rho(M) = rate, in closed form."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((size, size)))
    return rate * q


def test_the_margin_is_derived_from_the_maps_error_and_matches_the_differences_step():
    """Budget.certificate_margin's default: sqrt(800) x (step^2 + eps / step) + 800 eps at simulate_jacobian's step."""
    import inspect

    from symilc.lifted import Budget
    from symilc.lifted.budget import DIFFERENCE_STEP
    from symilc.simulation import simulate_jacobian

    assert inspect.signature(simulate_jacobian).parameters["step"].default == DIFFERENCE_STEP
    eps = np.finfo(float).eps
    expected = np.sqrt(800) * (1e-5 ** 2 + eps / 1e-5) + 800 * eps
    assert Budget().certificate_margin == pytest.approx(expected, rel=1e-12) and 3e-9 < expected < 4e-9
    with pytest.raises(SymilcValueError, match="certificate_margin"):
        Budget(certificate_margin=1e-4)          # not below neutral_trigger: a near-1 map might skip the analysis


@pytest.mark.parametrize("rate, certified", [(1 - 1e-3, True), (1 - 1e-12, False), (1 - 6e-16, False), (1.0, False)])
def test_every_certificate_path_clears_one_by_the_margin(rate, certified):
    """An exact contraction of 1 - 1e-3 is certified by the dense, the power-of-two and the matrix-free searches at
    k = 1 (||M||_2 = rate) and by the weighted one (some k: it waits for the chain to decay below ``Budget.decayed``,
    k near log(0.1) / log(rate) = 2 302); one within the margin of 1 (1 - 1e-12, a rounding's 1 - 6e-16) is certified
    by none, at any k up to kmax: ||M^k||_2 = rate^k > (1 - margin)^k."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import (
        Budget,
        contractive_power_of_two,
        operator_first_contractive_power,
        weighted_contractive_power,
    )

    budget = Budget(kmax=400)
    M = _scaled_rotation(30, rate)
    op = aslinearoperator(M)
    found = [first_contractive_power(M, budget.kmax, budget.certificate_margin),
             contractive_power_of_two(M, budget.kmax, budget.certificate_margin),
             operator_first_contractive_power(op, budget.kmax, 5000, budget=budget)[0],
             weighted_contractive_power(op, 0.01 * np.arange(30), 3000, 40_000, budget=budget).k]
    assert found[:3] == ([1, 1, 1] if certified else [None] * 3)
    assert (found[3] is not None and 2000 < found[3] <= 3000) if certified else found[3] is None
    assert analyze(M, budget).converges is certified and analyze(M, budget).monotone is certified


def test_a_transient_contraction_of_one_minus_1e_3_is_certified_at_the_closed_form_k():
    """M = [[a, c], [0, a]], a = 0.999: ||M^k||_2 = (q + sqrt(q^2 + 4 p^2)) / 2 with p = a^k, q = k a^(k-1) c, so the
    first k with ||M^k||_2 < (1 - margin)^k is known in closed form (1 623 for c = 0.003, far from a tie)."""
    from symilc.lifted import Budget

    a, c, margin = 0.999, 0.003, Budget().certificate_margin
    k = np.arange(1, 5000)
    p, q = a ** k, k * a ** (k - 1) * c
    closed = int(k[np.argmax((q + np.sqrt(q * q + 4 * p * p)) / 2 < (1 - margin) ** k)])
    assert closed == 1623
    assert first_contractive_power(np.array([[a, c], [0.0, a]]), 5000, margin) == closed
