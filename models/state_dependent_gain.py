"""A scalar delay plant whose input gain depends on the state:

    x' = -x + 0.5 x(t - tau) + (1 + 0.2 sin x) u,      y = x,      y_d = x_d = 0.5 sin t on T = 2 s

B(x) = 1 + 0.2 sin x lies in [0.8, 1.2]: the simulator, the laws (B_L along x_d), the lifted maps and
condition (7) (g_x(x_d) B(x_d) at t + tau_j) all take it as they take f. The paper's anticipatory law (5)
with L = 0.3 meets (7) yet diverges on the sampled grid; with a Butterworth(4) Q of 15 rad/s it converges
(`symilc verify state_dependent_gain --q-filter 15`).
"""

import casadi as ca

import symilc


def problem() -> symilc.Problem:
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="state-dependent gain")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=-x + 0.5*x_tau, B=1 + 0.2*ca.sin(x))
    plant.set_output(g=x)
    x_d = 0.5*ca.sin(t)
    return symilc.Problem(plant, reference=x_d, horizon=2.0, sample_time=0.02, delay_bounds=(0.04, 0.08),
                          delay=0.06, x0=[0.0], desired_state=x_d, gain=[[0.3]])
