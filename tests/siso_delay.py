"""A linear SISO plant with a state delay, for laws that need as many inputs as outputs (the model-free law):
x1' = x2, x2' = -k x1 - 0.8 x2 + 0.3 x1(t - tau) + u, y = x1. Time-invariant and linear, so its lifted input map
J is lower triangular Toeplitz and its time reversal R J R is J^T exactly."""

import casadi as ca

import symilc


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="siso delay")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    k = plant.parameter("k", nominal=2.0, bounds=(1.8, 2.2))
    plant.set_dynamics(f=ca.vertcat(x[1], -k * x[0] - 0.8 * x[1] + 0.3 * x_tau[0]), B=ca.vertcat(0, 1))
    plant.set_output(g=x[0])
    return symilc.Problem(plant, reference=t * ca.sin(2 * t), horizon=2.0, sample_time=0.05,
                          delay_bounds=(0.02, 0.05), delay=0.035)
