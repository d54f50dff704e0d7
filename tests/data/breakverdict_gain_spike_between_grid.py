"""x' = -x + 0.3 x(t - tau) + u, y = x, L(t) = 0.5 + 2 exp(-((t - 0.5025) / 3e-4)^2):
a gain spike between (7)'s grid points."""
import casadi as ca

import symilc


def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="gain spike")
    t = plant.t
    plant.set_dynamics(f=-plant.x + 0.3 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    L = 0.5 + 2.0 * ca.exp(-((t - 0.5025) / 3e-4) ** 2)
    return symilc.Problem(plant, reference=ca.sin(t), horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.06),
                          x0=[0.0], gain=L, desired_state=ca.sin(t))
