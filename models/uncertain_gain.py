"""A scalar delay plant with an uncertain input gain b in [0.5, 2.5] (nominal 1): x' = -x + 0.3 x(t - tau) + b u, y = x.

The paper's law with L = 0.5 scales the error derivative by about 1 - 2 L b / b_nominal = 1 - b per
iteration. With a Q-filter of cutoff 20 rad/s the sampled map's radius is 0.72 at the nominal b = 1
and crosses 1 near b = 2.05 (1.38 at the vertex b = 2.5): the worst vertex diverges while the nominal
plant converges. Without Q the radius stays below 1 up to b = 2 too, but only barely (0.98 at b = 1)
and a nominal run grows 4000-fold after reaching 6e-4 before it decays. Small (N = 20) for fast studies.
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
