"""A scalar delay plant with an uncertain input gain b in [0.5, 2.5] (nominal 1): x' = -x + 0.3 x(t - tau) + b u, y = x.

The paper's law with L = 0.5 scales the error derivative by about 1 - 2 L b / b_nominal = 1 - b per
iteration, so the nominal plant converges and the plants with b above about 2 diverge: the worst
vertex (b = 2.5) diverges while the nominal one converges. Small (N = 20 samples) for fast studies.
"""

import casadi as ca

import symilc


def problem(horizon: float = 1.0, sample_time: float = 0.05, delay_bounds=(0.02, 0.06)) -> symilc.Problem:
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="uncertain input gain")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    b = plant.parameter("b", nominal=1.0, bounds=(0.5, 2.5))
    plant.set_dynamics(f=-x + 0.3 * x_tau, B=b)
    plant.set_output(g=x)
    return symilc.Problem(plant, reference=ca.sin(t), horizon=horizon, sample_time=sample_time,
                          delay_bounds=delay_bounds, x0=[0.0], gain=0.5, desired_state=ca.sin(t))
