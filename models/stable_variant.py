"""The seed example with a stable drift (-2 x1, -5 x2) and a realizable reference.

y_d = g(x_d(t)) for x_d = [0.5 + 0.3 sin 0.5t, 1 + 0.5 cos 0.3t]. Condition (7) holds along x_d
with the paper's gain, yet the anticipatory law (5) diverges: the case FINDINGS.md measured at a
sampled-map spectral radius of about 1.32 (faithful scheme, bounds [0.02, 0.05], dT = 0.05, T = 5).
"""

import casadi as ca

import symilc


def problem(horizon: float = 5.0) -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="stable variant")
    x, xd, t = plant.x, plant.x_delayed, plant.t
    B = ca.blockcat([[2*t + 1, t**2], [1 - t, 1]])
    plant.set_dynamics(
        f=ca.vertcat(-2*x[0] + 3*ca.sin(xd[1]), -5*x[1] + 2*ca.cos(xd[0])),
        B=B,
        w=ca.vertcat(0.4*ca.cos(0.1*ca.pi*t), 0.6*ca.cos(0.1*ca.pi*t)),
    )
    g = ca.vertcat(2*x[0]*ca.sin(x[1]), x[1]*ca.cos(x[0]))
    plant.set_output(g=g, v=ca.vertcat(0.1*ca.sin(0.1*ca.pi*t), 0.2*ca.sin(0.1*ca.pi*t)))
    x_d = ca.vertcat(0.5 + 0.3*ca.sin(0.5*t), 1 + 0.5*ca.cos(0.3*t))
    return symilc.Problem(
        plant,
        reference=ca.substitute(g, x, x_d),
        horizon=horizon, sample_time=0.05,
        delay_bounds=(0.02, 0.05), delay=0.035,
        x0=[1.0, 0.0],
        gain=ca.diag(ca.vertcat(0.01, 0.02)) @ B,
        desired_state=x_d,
    )
