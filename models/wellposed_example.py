"""A well-posed demonstration of the method: g a global diffeomorphism, a realizable y_d.

Bounded, well-conditioned B(t)
(det in [1.02, 4.54], cond <= 2.44), g a global diffeomorphism with bounded g_x
(det in [1.5, 2.5]), a realizable y_d = g(x_d), and the paper's w, v, T, sample time and x(0).

No gain is proposed here: symilc synthesizes one (`symilc synthesize`).
"""

import casadi as ca

import symilc


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="well-posed example")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(
        f=ca.vertcat(-2*x[0] + 3*ca.sin(x_tau[1]), -5*x[1] + 2*ca.cos(x_tau[0])),
        B=ca.blockcat([[2 + ca.sin(0.5*t), 1], [-0.5, 1 + 0.5*ca.cos(0.3*t)]]),
        w=ca.vertcat(0.4*ca.cos(0.1*ca.pi*t), 0.6*ca.cos(0.1*ca.pi*t)),
    )
    g = ca.vertcat(2*x[0] + ca.sin(x[1]), x[1] + 0.5*ca.cos(x[0]))
    plant.set_output(g=g, v=ca.vertcat(0.1*ca.sin(0.1*ca.pi*t), 0.2*ca.sin(0.1*ca.pi*t)))
    x_d = ca.vertcat(0.5 + 0.3*ca.sin(0.5*t), 1 + 0.5*ca.cos(0.3*t))
    return symilc.Problem(
        plant,
        reference=ca.substitute(g, x, x_d),
        horizon=10.0, sample_time=0.05,
        delay_bounds=(0.02, 0.05), delay=0.035,
        x0=[1.0, 0.0],
        desired_state=x_d,
    )
