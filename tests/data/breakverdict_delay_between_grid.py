"""tests/test_coverage.py's delay spike, moved between the quarter-sample grid points (0.08, 0.09) and narrowed:
x' = Phi(x - x(t - tau)) + u, y = x, x_d = t, Phi' = K exp(-((d - 0.085) / 0.001)^2)."""
import casadi as ca
import numpy as np

import symilc

K, C, W = 12.0, 0.085, 0.001

def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="delay spike between grid points")
    x, xt, t = plant.x[0], plant.x_tau[0], plant.t
    plant.set_dynamics(f=K * W * np.sqrt(np.pi) / 2 * ca.erf((x - xt - C) / W), B=1.0)
    plant.set_output(g=x)
    plant.set_history(t)
    return symilc.Problem(plant, reference=t, horizon=1.0, sample_time=0.04, delay_bounds=(0.04, 0.1),
                          desired_state=t, x0=[0.0], gain=0.45, delay=0.07)
