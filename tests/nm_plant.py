"""An n > m nonlinear delay plant (3 states, 2 inputs, 2 outputs) at any horizon: law (6) cannot move x_k(0) out of
range B(0), so the sampled map has a family of fixed points at every N.

    x' = B h(x, x(t - tau)) + e3 (-1.5 s + 0.6 x1),   s = l^T x = x3 - 0.5 x1 - 0.3 x2,   B = [e1 + 0.5 e3, e2 + 0.3 e3]
    h = (-x1 + 0.3 tanh(x2(t - tau)) + 0.2 s,  -2 x2 + 0.5 sin(x1(t - tau)))
    y = (x1 + 0.2 sin(x3),  x2 + 0.1 tanh(x1))

l^T B = 0, so the unactuated coordinate s obeys s' = -1.5 s + 0.6 x1 whatever u: with x1_d = a sin(w t) its
periodic solution is closed-form (period 2 pi / 6 s: every horizon from N = 200 on covers it twice), which makes
x_d exact (Assumption 1 holds at every delay). tau in [0.03, 0.07], dT = 0.01, L = B K with K = 0.25 I (so
B_L = K), the paper's law with a Q-filter at 20 rad/s.

The x0 block of the sampled map is I - Itilde L(0) g_x(x_d(0)) = I - B K g_x(x_d(0)) (Itilde B = B): eigenvalue 1
(the fixed-point family) and two others in closed form (``x0_eigenvalues``); the u block's radius is below them
(0.726 / 0.732 / 0.733 at N = 200 / 500 / 1 000 by LAPACK on the formed block), so the map's rate is the largest
of the others, at every N.
"""

import casadi as ca
import numpy as np

import symilc

K = 0.25
A, W, LAM, C = 0.4, 6.0, 1.5, 0.6   # x1_d = A sin(W t), x2_d = 0.3 (1 - cos(W t)); s' = -LAM s + C x1
B = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.3]])


def problem(N: int = 200) -> symilc.Problem:
    plant = symilc.Plant(states=3, inputs=2, outputs=2, name="n > m tanh/sin delay plant")
    x, xt, t = plant.x, plant.x_tau, plant.t
    s = x[2] - 0.5 * x[0] - 0.3 * x[1]
    h = ca.vertcat(-x[0] + 0.3 * ca.tanh(xt[1]) + 0.2 * s, -2 * x[1] + 0.5 * ca.sin(xt[0]))
    plant.set_dynamics(f=ca.DM(B) @ h + ca.vertcat(0, 0, -LAM * s + C * x[0]), B=ca.DM(B))
    g = ca.vertcat(x[0] + 0.2 * ca.sin(x[2]), x[1] + 0.1 * ca.tanh(x[0]))
    plant.set_output(g=g)
    x1 = A * ca.sin(W * t)
    x2 = 0.3 * (1 - ca.cos(W * t))
    s_d = C * A * (LAM * ca.sin(W * t) - W * ca.cos(W * t)) / (LAM ** 2 + W ** 2)   # the periodic solution
    x_d = ca.vertcat(x1, x2, s_d + 0.5 * x1 + 0.3 * x2)
    x_d0 = np.array(ca.evalf(ca.substitute(x_d, t, 0.0))).reshape(-1)
    return symilc.Problem(plant, reference=ca.substitute(g, x, x_d), horizon=N * 0.01, sample_time=0.01,
                          delay_bounds=(0.03, 0.07), delay=0.05, desired_state=x_d,
                          x0=x_d0 + np.array([0.05, -0.02, 0.04]), gain=B @ (K * np.eye(2)))


def x0_eigenvalues() -> np.ndarray:
    """|eigenvalues| of I - B K g_x(x_d(0)) from the formulas above (x_d(0) = (0, 0, s_d(0))), largest first."""
    x3 = C * A * (-W) / (LAM ** 2 + W ** 2)
    gx = np.array([[1.0, 0.0, 0.2 * np.cos(x3)], [0.1, 1.0, 0.0]])   # d/dx (x1 + 0.2 sin x3, x2 + 0.1 tanh x1) at x1 = 0
    return np.sort(np.abs(np.linalg.eigvals(np.eye(3) - B @ (K * np.eye(2)) @ gx)))[::-1]


def law(p: symilc.Problem):
    return symilc.PaperLaw(p, q_filter=20.0)
