"""The seed example with a stable drift (-2 x1, -5 x2) and a realizable reference.

y_d = g(x_d(t)) for x_d = [0.5 + 0.3 sin 0.5t, 1 + 0.5 cos 0.3t], on T = 5 s. The proposed gain is
the constant L that fits condition (7) along x_d in least squares (symilc.condition.least_squares_gain,
computed when the model loads): (7) then holds along x_d (sup rho about 0.87), yet the anticipatory
law (5) diverges -- the sampled map's spectral radius is about 1.32 (faithful scheme, bounds
[0.02, 0.05], dT = 0.05), as docs/findings.md records. The paper's printed gain diag(0.01, 0.02) B(t)
fails (7) on this model (sup rho = 2.43 at t = 5, because B(t) grows like t^2).
"""

import casadi as ca

import symilc
from symilc.condition import least_squares_gain


def problem(horizon: float = 5.0) -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="stable variant")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(
        f=ca.vertcat(-2*x[0] + 3*ca.sin(x_tau[1]), -5*x[1] + 2*ca.cos(x_tau[0])),
        B=ca.blockcat([[2*t + 1, t**2], [1 - t, 1]]),
        w=ca.vertcat(0.4*ca.cos(0.1*ca.pi*t), 0.6*ca.cos(0.1*ca.pi*t)),
    )
    g = ca.vertcat(2*x[0]*ca.sin(x[1]), x[1]*ca.cos(x[0]))
    plant.set_output(g=g, v=ca.vertcat(0.1*ca.sin(0.1*ca.pi*t), 0.2*ca.sin(0.1*ca.pi*t)))
    x_d = ca.vertcat(0.5 + 0.3*ca.sin(0.5*t), 1 + 0.5*ca.cos(0.3*t))
    task = dict(reference=ca.substitute(g, x, x_d), horizon=horizon, sample_time=0.05,
                delay_bounds=(0.02, 0.05), delay=0.035, x0=[1.0, 0.0], desired_state=x_d)
    return symilc.Problem(plant, gain=least_squares_gain(symilc.Problem(plant, **task)), **task)

