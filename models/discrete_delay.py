"""A discrete-time plant with an integer state delay (sampled plants as identified, e.g. the MathWorks ILC examples):

    x_{i+1} = A x_i + A_d x_{i-d} + B u_i,   y_i = C x_i,   d in [2, 5] samples of dT = 0.02 (true d = 3)

A has the eigenvalue -0.5 (negative real: no continuous-time plant sampled with a held input has it). The paper's
law (5)+(6) is a continuous-time law; the model-based laws apply (`symilc verify discrete_delay --law noilc`).
"""

import casadi as ca
import numpy as np

import symilc

A = np.array([[-0.5, 0.2], [0.1, 0.6]])
A_D = np.array([[0.1, 0.0], [0.05, -0.1]])
B = np.array([[1.0], [0.5]])
C = np.array([[1.0, 1.0]])


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="discrete delay", discrete=True)
    x, x_tau, t = plant.x, plant.x_tau, plant.t   # x_tau stands for x_{i-d}
    plant.set_dynamics(f=ca.DM(A) @ x + ca.DM(A_D) @ x_tau, B=ca.DM(B))
    plant.set_output(g=ca.DM(C) @ x)
    return symilc.Problem(plant, reference=ca.sin(2 * t), horizon=1.0, sample_time=0.02, delay_bounds=(0.04, 0.1),
                          delay=0.06)
