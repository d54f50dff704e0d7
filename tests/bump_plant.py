"""A scalar delay plant whose input gain peaks narrowly inside its parameter box (a test plant).

x' = -x + 0.3 x(t - tau) + b(p) u, y = x, x_d = sin t, L = 0.5, tau in [0.02, 0.06], dT = 0.05 (N = 20), with
b = 1 + 1.5 exp(-((p - 0.62) / 0.08)^2), p in [0, 1], nominal 0: b is 1 to 1e-20 at the nominal point and at both
bounds, below 1.16 at every point of verify's axis grid (0, 0.25, 0.5, 0.75, 1) and of the cells' 3^d grid of
[0.5, 1], and 2.5 at p = 0.62. (7) is |1 - L (b + b) / b(0)| = |1 - b(p) / b(0)| (b constant in t): 1.5 at the peak.
"""

import casadi as ca
import numpy as np

import symilc


def gain(p):
    """b(p), for a number or a CasADi symbol."""
    exp = ca.exp if isinstance(p, (ca.SX, ca.MX)) else np.exp
    return 1 + 1.5 * exp(-((p - 0.62) / 0.08) ** 2)


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="bump gain")
    p = plant.parameter("p", nominal=0.0, bounds=(0.0, 1.0))
    plant.set_dynamics(f=-plant.x + 0.3 * plant.x_tau, B=gain(p))
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=ca.sin(plant.t), horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.06),
                          x0=[0.0], gain=0.5, desired_state=ca.sin(plant.t))
