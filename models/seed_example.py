"""The paper's Section 4 example, exactly as printed (Wang & Wang).

The paper prints the gain as "L = [0.01; 0.02] B(t)". A 2 x 1 column times the 2 x 2 B(t) is not
defined; L must be n x r = 2 x 2, so the column is read as the diagonal: L(t) = diag(0.01, 0.02) B(t).
(The other reading, B(t) diag(0.01, 0.02), is discussed in docs/findings.md.)
"""

import casadi as ca

import symilc


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="seed example")
    x, x_tau, u, t = plant.x, plant.x_tau, plant.u, plant.t   # CasADi SX; x_tau stands for x(t - tau)
    plant.set_dynamics(
        f=ca.vertcat(2*x[0] + 3*ca.sin(x_tau[1]), 5*x[1] + 2*ca.cos(x_tau[0])),
        B=ca.blockcat([[2*t + 1, t**2], [1 - t, 1]]),
        w=ca.vertcat(0.4*ca.cos(0.1*ca.pi*t), 0.6*ca.cos(0.1*ca.pi*t)),  # optional; may use x and t
    )
    plant.set_output(
        g=ca.vertcat(2*x[0]*ca.sin(x[1]), x[1]*ca.cos(x[0])),
        v=ca.vertcat(0.1*ca.sin(0.1*ca.pi*t), 0.2*ca.sin(0.1*ca.pi*t)),  # optional; uses t
    )
    return symilc.Problem(
        plant,
        reference=ca.vertcat(2*t**2 - 3, 1 + t**3),  # y_d(t), symbolic in plant.t
        horizon=10.0, sample_time=0.05,
        delay_bounds=(0.02, 0.05), delay=0.035,        # estimated bounds tau1, tau2; the true tau
        x0=[1.0, 0.0],                                  # x_1(0); u_1 = 0 unless u0= is given
        gain=ca.diag(ca.vertcat(0.01, 0.02)) @ ca.blockcat([[2*t + 1, t**2], [1 - t, 1]]),
    )
