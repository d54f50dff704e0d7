"""rockit's iterative-learning example (meco-group/rockit, examples/iterative_learning.py) as a symilc problem.

A pendulum x1' = x2, x2' = (-c x2 - 9.81 m L sin x1 + u) / (I + m L^2), y = x1, without delay. The true plant has
m = I = L = c = 1 (the parameters' nominal values); rockit's model has m = I = 1.2, L = c = 0.9 (``MODEL``).
rockit samples 100 intervals of 0.1 s and compares y at t = 0.1 k (k = 0..99) with sin(tgrid[k]),
tgrid = linspace(0, 10, 100): the reference here is sin(t 100 / 99), so that y_d(0.1 k) = sin(10 k / 99), and the
horizon is 9.9 s (100 output samples; u at t = 9.9 acts after the last one). Its model trial is RK4 with 4 steps
per interval (``MultipleShooting(N=100, M=4, intg='rk')``), its plant CVODES (an accurate integration).
"""

import casadi as ca

import symilc

MODEL = [1.2, 1.2, 0.9, 0.9]          # m, I, L, c of rockit's model
MOVE_PENALTY = 1e-3                    # rockit's weight on (u - u_prev)^2 against (y_ref - y)^2
MODEL_SUBSTEPS = 4                     # rockit's RK4 steps per interval on the model
ERROR_NORMS = [6.884485, 0.601923, 0.210806, 0.152830, 0.133913]   # ||y_ref - y_k||_2, trials 0..4
LAST_ERROR_NORM = 0.092626                                           # trial 10


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="rockit pendulum")
    x, t = plant.x, plant.t
    m = plant.parameter("m", nominal=1.0, bounds=(0.8, 1.3))
    inertia = plant.parameter("I", nominal=1.0, bounds=(0.8, 1.3))
    length = plant.parameter("L", nominal=1.0, bounds=(0.8, 1.3))
    c = plant.parameter("c", nominal=1.0, bounds=(0.8, 1.3))
    J = inertia + m * length ** 2
    plant.set_dynamics(f=ca.vertcat(x[1], (-c * x[1] - 9.81 * m * length * ca.sin(x[0])) / J),
                       B=ca.vertcat(0, 1 / J))
    plant.set_output(g=x[0])
    return symilc.Problem(plant, reference=ca.sin(t * 100 / 99), horizon=9.9, sample_time=0.1,
                          delay_bounds=(0.0, 0.0), x0=[0.0, 0.0], name="rockit pendulum")
