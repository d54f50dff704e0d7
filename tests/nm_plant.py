"""An n > m nonlinear delay plant (3 states, 2 inputs, 2 outputs) at any horizon: law (6) cannot move x_k(0) out of
range B(0), so the sampled map has a family of fixed points at every N, and its rate is the x0 block's, in closed form.

    x' = B (u + h) + e3 (-LAM s + C sin(W t)),   h = (0.3 tanh(s(t - tau)),  0.5 sin(s(t - tau)))
    s = l^T x = x3 - 0.5 x1 - 0.3 x2,   B = [e1 + 0.5 e3, e2 + 0.3 e3]
    y = (x1 + 0.2 x2 + 0.2 sin(s),  x2 + 0.1 x1 + 0.1 tanh(s))

l^T B = 0, so the unactuated coordinate s obeys s' = -LAM s + C sin(W t) whatever u: its periodic solution is closed
form, which makes x_d exact at every delay and horizon (Assumption 1 holds). The actuated coordinates integrate
u + h: the delayed nonlinear coupling h acts on them from s, which no input moves. tau in [0.03, 0.07], dT = 0.01,
L = K B with the scalar K = 0.25 (so B_L = K I), the paper's law with a Q-filter at 20 rad/s.

Why this structure. The output's nonlinear terms read only s, so g_x B = G = [[1, 0.2], [0.1, 1]] at every point,
and the input reaches the output through integrators: dy/du is G times a running sum, exactly, at every N. The u
block of the sampled map is then Q (I - K G (S1 + S2)) (S1, S2 the law's look-ahead by tau1, tau2) whatever the
horizon, and its powers contract in the 2-norm faster than the x0 block's rate from a k that does not depend on N
(the blocks of two horizons differ only near the horizon's two ends: ||A_uu^k||_2 is the same at N = 200 and 500,
docs/guide/verdict.md). A plant whose actuated states feel their own feedback (x1' = -x1 + u1 ...) has no such bound:
there d e / d t does not respond to a slow input (the plant's DC gain turns the derivative to zero), so the D-type
update leaves slow inputs almost unchanged, and the transient of the u block's powers lasts longer the longer the
horizon; a 200-iteration loop then measures that transient, not the radius.

The x0 block of the sampled map is I - Itilde L(0) g_x(x_d(0)) = I - K B g_x (Itilde B = B): eigenvalue 1 (the
fixed-point family, null g_x) and 1 - K eig(G) = 1 - K (1 +- sqrt(0.2 * 0.1)) (``x0_eigenvalues``), the largest of
which, 0.75 + 0.25 sqrt(0.02) = 0.785355, is the map's rate at every N.
"""

import casadi as ca
import numpy as np

import symilc

K = 0.25
A, W, LAM, C = 0.4, 6.0, 1.5, 0.6   # x1_d = A sin(W t), x2_d = 0.3 (1 - cos(W t)); s' = -LAM s + C sin(W t)
B = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.3]])
G = np.array([[1.0, 0.2], [0.1, 1.0]])   # g_x B: the output's linear part on the actuated coordinates
Q_CUTOFF = 20.0


def problem(N: int = 200, feedback: float = 0.0) -> symilc.Problem:
    """The plant on N samples; ``feedback`` a > 0 adds -a (x1, 2 x2) to h: the counterexample of the module
    docstring (the same x0 block, a u block whose 2-norm transient grows with N)."""
    plant = symilc.Plant(states=3, inputs=2, outputs=2, name="n > m integrating tanh/sin delay plant")
    x, xt, t = plant.x, plant.x_tau, plant.t
    s = x[2] - 0.5 * x[0] - 0.3 * x[1]
    s_lag = xt[2] - 0.5 * xt[0] - 0.3 * xt[1]
    h = ca.vertcat(0.3 * ca.tanh(s_lag) - feedback * x[0], 0.5 * ca.sin(s_lag) - 2 * feedback * x[1])
    plant.set_dynamics(f=ca.DM(B) @ h + ca.vertcat(0, 0, -LAM * s + C * ca.sin(W * t)), B=ca.DM(B))
    g = ca.vertcat(x[0] + G[0, 1] * x[1] + 0.2 * ca.sin(s), x[1] + G[1, 0] * x[0] + 0.1 * ca.tanh(s))
    plant.set_output(g=g)
    x1 = A * ca.sin(W * t)
    x2 = 0.3 * (1 - ca.cos(W * t))
    s_d = C * (LAM * ca.sin(W * t) - W * ca.cos(W * t)) / (LAM ** 2 + W ** 2)   # the periodic solution
    x_d = ca.vertcat(x1, x2, s_d + 0.5 * x1 + 0.3 * x2)
    x_d0 = np.array(ca.evalf(ca.substitute(x_d, t, 0.0))).reshape(-1)
    return symilc.Problem(plant, reference=ca.substitute(g, x, x_d), horizon=N * 0.01, sample_time=0.01,
                          delay_bounds=(0.03, 0.07), delay=0.05, desired_state=x_d,
                          x0=x_d0 + np.array([0.05, -0.02, 0.04]), gain=B * K)


def x0_eigenvalues() -> np.ndarray:
    """|eigenvalues| of the x0 block I - K B g_x from the formulas above, largest first: 1 (g_x has a null
    direction: n = 3 > 2 outputs) and 1 - K (1 -+ sqrt(G12 G21)) (B g_x and g_x B = G share their nonzero
    eigenvalues, 1 +- sqrt(G12 G21))."""
    root = np.sqrt(G[0, 1] * G[1, 0])
    return np.array([1.0, 1.0 - K * (1.0 - root), 1.0 - K * (1.0 + root)])


def law(p: symilc.Problem):
    return symilc.PaperLaw(p, q_filter=Q_CUTOFF)
