"""state_dependent_gain with B(x, p) = 1 + 0.2 sin x + 10 p (1 - exp(-(x/1.5)^6)): the same near x_d at every p,
11 times the model's far from it when p = 1; the first trial u_1 = 3 drives x there."""
import casadi as ca

import symilc


def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="far B")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    p = plant.parameter("p", nominal=0.0, bounds=(0.0, 1.0))
    plant.set_dynamics(f=-x + 0.5*x_tau, B=1 + 0.2*ca.sin(x) + 10*p*(1 - ca.exp(-(x/1.5)**6)))
    plant.set_output(g=x)
    x_d = 0.5*ca.sin(t)
    return symilc.Problem(plant, reference=x_d, horizon=2.0, sample_time=0.02, delay_bounds=(0.04, 0.08),
                          delay=0.06, x0=[0.0], u0=[3.0], desired_state=x_d, gain=[[0.3]])
