"""A plant whose delay spans several samples: tau in [0.04, 0.1] at dT = 0.02 (2 to 5 samples), n = m = 2.

    x1' = -x1 + 0.5 sin(x2(t - tau)) + [B(t) u]_1,      x2' = -1.5 x2 + 0.5 x1(t - tau) + [B(t) u]_2
    B(t) = [[1 + 0.2 sin t, 0.3], [-0.2, 1]],          y = [x1 + 0.2 sin x2, x2 + 0.1 x1^2]

The proposed gain is the constant L fitting condition (7) along x_d in least squares
(symilc.condition.least_squares_gain): (7) holds, yet the paper's anticipatory law (5) diverges on the
sampled grid (see `symilc verify multi_sample_delay`); the model-based laws converge
(`symilc learn multi_sample_delay --law newton`).
"""

import casadi as ca

import symilc
from symilc.condition import least_squares_gain


def problem(delay: float = 0.07) -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="multi-sample delay")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.5*ca.sin(x_tau[1]), -1.5*x[1] + 0.5*x_tau[0]),
                       B=ca.blockcat([[1 + 0.2*ca.sin(t), 0.3], [-0.2, 1]]))
    g = ca.vertcat(x[0] + 0.2*ca.sin(x[1]), x[1] + 0.1*x[0]**2)
    plant.set_output(g=g)
    x_d = ca.vertcat(0.3*ca.sin(2*t), 0.2 + 0.2*ca.cos(t))
    task = dict(reference=ca.substitute(g, x, x_d), horizon=2.0, sample_time=0.02, delay_bounds=(0.04, 0.1),
                delay=delay, x0=[0.0, 0.0], desired_state=x_d)
    return symilc.Problem(plant, gain=least_squares_gain(symilc.Problem(plant, **task)), **task)
