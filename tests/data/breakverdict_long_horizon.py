"""x' = -x + 0.3 x(t - tau) + b u, y = x, b in [0.6, 1.4], N = 2000 (T = 2, dT = 1 ms)."""
import casadi as ca

import symilc


def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="long horizon")
    b = plant.parameter("b", nominal=1.0, bounds=(0.6, 1.4))
    plant.set_dynamics(f=-plant.x + 0.3 * plant.x_tau, B=b)
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=ca.sin(plant.t), horizon=2.0, sample_time=0.001, delay_bounds=(0.0015, 0.0035),
                          x0=[0.0], gain=0.5, desired_state=ca.sin(plant.t))
