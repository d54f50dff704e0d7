"""A nonlinear plant with a state delay whose output has relative degree two:

    x1' = x2,   x2' = -2 x1 - x2 - 0.5 x1^3 + 0.5 sin(x1(t - tau)) + u,   y = x1,   y_d = 0.5 (1 - cos 2t), T = 1 s

g_x B = [1, 0] [0, 1]^T = 0, so the paper's law (5)+(6) does not apply (`symilc verify relative_degree_two`
exits 1 and says so); r = 1 < n = 2 leaves no unique x_d. The model-based laws need neither: verify linearizes
them along their own fixed point on the model (`symilc verify relative_degree_two --law noilc --weights 1 1e-11`).
"""

import casadi as ca

import symilc


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="nonlinear relative degree two")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.vertcat(x[1], -2*x[0] - x[1] - 0.5*x[0]**3 + 0.5*ca.sin(x_tau[0])), B=ca.vertcat(0, 1))
    plant.set_output(g=x[0])
    return symilc.Problem(plant, reference=0.5*(1 - ca.cos(2*t)), horizon=1.0, sample_time=0.02,
                          delay_bounds=(0.04, 0.08), delay=0.06)
