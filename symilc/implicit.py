"""The implicit step of the trial (both builds) for stiff plants: the 3-stage Radau IIA collocation method.

Radau IIA with three stages (nodes c = (4 - sqrt 6)/10, (4 + sqrt 6)/10, 1) has order 5 at the step
ends, stage order 3, and is L-stable: its stability function

    R(z) = (1 + 2 z/5 + z^2/20) / (1 - 3 z/5 + 3 z^2/20 - z^3/60)

satisfies |R(z)| <= 1 on the whole left half plane and R(z) -> 0 as z -> -inf, so a decaying mode of
any stiffness decays in one step, where RK4 needs h |mu| <= 2.785. It is stiffly accurate (the last
stage is the step's end), so the end state solves the collocation equations exactly at t + h.

The stage equations Z_q = h sum_j a_qj F(t + c_j h, x + Z_j) are solved by simplified Newton: the
iteration matrix I - h (A kron J) uses the CasADi Jacobian J = dF/dx at the step's start (F the
whole right-hand side, f + B u + w, and for tau = 0 also df/dx(t - tau)), inverted once per step;
``iterations`` fixed Newton steps from Z = 0 (one step is exact on a plant linear in x, since the
Jacobian is then exact). The last Newton increment measures convergence: when it exceeds ``accuracy``
(1 + |x|), the step's state is set to +inf, so that the trial stops there as non-finite and says so
(``symilc.simulation``) instead of returning an unconverged state.

The delayed state x(t + c_q h - tau) at the stages comes from the stored trajectory like the explicit
step's: the step is restricted to h <= tau1 (the lower delay bound; ``delay_floor``), so every lookup
lands in a finished step and the delay term is explicit; tau = 0 is handled by iterating (the delayed
state is the stage state itself, inside Newton).

A held input jumps at every sample time, and its echoes through the delay at the cuts k tau mod dT:
each jump starts a transient of the fast modes, over a time 1/|mu| much shorter than a step. Radau
damps it correctly at the step's end, but a step that does not resolve it misses its integral,
and where the transient enters a slow state through a nonlinearity (sin x1 of a fast actuator x1)
that is an error of order |jump|^2 / |mu| per jump. So the steps after every cut are graded: K
steps of h / 2^K, h / 2^(K-1), ..., h / 2 before the regular steps h = dT / substeps, K the levels
that bring the first one's h (rho(A) + rho(A_tau)) to ``GRADED`` at the chosen step
(``graded_levels``); the sweep build, whose cuts move with tau, inserts the graded steps' nodes after every
cut at run time (``simulation._sweep_trial``). K stays fixed when the step is refined, so that every step halves with h and
a Richardson estimate from m and 2m steps sees the graded steps' error too.

Dense output: the collocation polynomial of degree 3 through (0, x), (c_q, x + Z_q), of order
h^4 inside the step (stage order 3 plus one) and exact at the nodes. It is stored in the same
segment form as the explicit step's (x and x' at both ends of the step): a cubic is its Hermite
interpolant, so the delayed lookups read it exactly. x' at the ends is the polynomial's slope, not F
evaluated at the end state (which would multiply the end state's error by the stiffness).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

SQ6 = math.sqrt(6.0)
NODES = ((4 - SQ6) / 10, (4 + SQ6) / 10, 1.0)
COEFFICIENTS = np.array([[(88 - 7 * SQ6) / 360, (296 - 169 * SQ6) / 1800, (-2 + 3 * SQ6) / 225],
                         [(296 + 169 * SQ6) / 1800, (88 + 7 * SQ6) / 360, (-2 - 3 * SQ6) / 225],
                         [(16 - SQ6) / 36, (16 + SQ6) / 36, 1 / 9]])
ORDER = 5
NAME = "Radau IIA"


def stability_function(z: np.ndarray) -> np.ndarray:
    """Radau IIA's R(z): one step's factor on a mode x' = mu x, z = mu h."""
    z = np.asarray(z, dtype=complex)
    return (1 + 2 * z / 5 + z**2 / 20) / (1 - 3 * z / 5 + 3 * z**2 / 20 - z**3 / 60)


def _slopes() -> tuple[np.ndarray, np.ndarray]:
    """Weights on (x, X_1, X_2, X_3) of the collocation cubic's slope d/dtheta at theta = 0 and 1."""
    nodes = np.array([0.0, *NODES])
    inverse = np.linalg.inv(np.vander(nodes, 4, increasing=True))   # values -> monomial coefficients
    return inverse[1], np.array([1.0, 2.0, 3.0]) @ inverse[1:]


START_SLOPE, END_SLOPE = _slopes()


def delay_floor(sample_time: float, shortest_delay: float) -> int:
    """The fewest steps per sample interval that keep every step at most ``shortest_delay`` long (1
    when the delay is 0, handled by iterating)."""
    if shortest_delay <= 0:
        return 1
    return max(1, math.ceil(sample_time / shortest_delay - 1e-9))


def radau_step(rhs, jacobian, x: ca.SX, h: float, iterations: int, accuracy: float):
    """One Radau IIA step of length ``h`` from state ``x`` (module docstring).

    Parameters
    ----------
    rhs : callable (q, state) -> x' at stage q (0, 1, 2: times t + c_q h) for that state
    jacobian : SX, the Jacobian dF/dx at the step's start (n x n)
    h : float > 0 (the fixed build), or SX (the sweep build, where the step depends on the delay and is 0
        between two nodes that coincide: then the step returns x and slopes 0)
    iterations : int >= 2, simplified Newton steps
    accuracy : float, the last Newton increment allowed, relative to 1 + |x|

    Returns
    -------
    (end state, x' at the start, x' at the end): the dense output's segment data; the end state is
    +inf where Newton did not converge.
    """
    n = x.numel()
    A = ca.DM(COEFFICIENTS)
    iteration = ca.SX.eye(3 * n) - h * ca.kron(A, jacobian)
    inverse = ca.solve(iteration, ca.SX.eye(3 * n))
    couple = h * ca.kron(A, ca.DM.eye(n))
    Z = ca.SX.zeros(3 * n)
    increment = Z
    for _ in range(iterations):
        stages = ca.vertcat(*[rhs(q, x + Z[q * n:(q + 1) * n]) for q in range(3)])
        increment = -ca.mtimes(inverse, Z - ca.mtimes(couple, stages))
        Z = Z + increment
    values = [x] + [x + Z[q * n:(q + 1) * n] for q in range(3)]
    d_start = sum((w * v for w, v in zip(START_SLOPE, values)), ca.SX.zeros(n))
    d_end = sum((w * v for w, v in zip(END_SLOPE, values)), ca.SX.zeros(n))
    if isinstance(h, ca.SX):    # a step of length 0: Z = 0, and the slopes' rounding is not divided by 0
        d_start, d_end = (ca.if_else(h > 0, d / ca.if_else(h > 0, h, 1), 0) for d in (d_start, d_end))
    else:
        d_start, d_end = d_start / h, d_end / h
    converged = ca.mmax(ca.fabs(increment)) <= accuracy * (1 + ca.mmax(ca.fabs(x)))
    end = ca.if_else(converged, values[3], ca.inf * ca.SX.ones(n))
    return end, d_start, d_end


@dataclass(frozen=True)
class ImplicitStep:
    """How the builds take the implicit step: ``iterations`` simplified Newton steps, the last
    increment at most ``accuracy`` (1 + |x|); the steps after every cut graded over ``levels`` halvings
    (0: not graded; ``graded_levels``)."""

    iterations: int
    accuracy: float
    levels: int = 0


GRADED = 0.5   # the first step after a cut keeps h (rho(A) + rho(A_tau)) at about this


def graded_levels(stability: float) -> int:
    """The halvings K of the graded steps after a cut (module docstring): 0 when the regular step already
    resolves the fastest mode, ``stability`` = h (rho(A) + rho(A_tau)) at the regular step h."""
    return math.ceil(math.log2(stability / GRADED)) if stability > GRADED else 0
