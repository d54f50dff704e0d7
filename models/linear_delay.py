"""A linear delay plant for exact checks: x' = A x + A_d x(t - tau) + B u, y = C x.

Its lifted trial-to-trial maps can be written down independently of symilc's nonlinear machinery.
The parameter ``a`` scales the delayed coupling, for robust-design tests.
"""

import casadi as ca
import numpy as np

import symilc

A = np.array([[-1.0, 0.5], [0.0, -2.0]])
A_D = np.array([[0.2, 0.0], [0.3, -0.1]])
B = np.array([[1.0, 0.0], [0.5, 1.0]])
C = np.array([[1.0, 0.0], [0.0, 1.0]])


def problem(delay_bounds=(0.02, 0.05), delay=0.037, horizon=2.0, sample_time=0.05) -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="linear delay plant")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    a = plant.parameter("a", nominal=1.0, bounds=(0.8, 1.2))
    plant.set_dynamics(f=ca.mtimes(ca.DM(A), x) + a*ca.mtimes(ca.DM(A_D), x_tau), B=ca.DM(B))
    plant.set_output(g=ca.mtimes(ca.DM(C), x))
    return symilc.Problem(
        plant,
        reference=ca.vertcat(ca.sin(t), 1 - ca.cos(2*t)),
        horizon=horizon, sample_time=sample_time,
        delay_bounds=delay_bounds, delay=delay,
        x0=[0.0, 0.0],
        gain=0.5*np.eye(2),
    )
