"""state_dependent_gain with an f-only bump c(p) x, p in [0, 1], centred at 0.6 and 0.008 wide (c = 6 there).

verify --q-filter 15 certifies the box; the map at p = 0.6 has radius 1.28 and the loop there diverges."""
import casadi as ca

import symilc

H, P0, W = 6.0, 0.6, 0.008

def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="q bump")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    p = plant.parameter("p", nominal=0.0, bounds=(0.0, 1.0))
    c = H * ca.exp(-((p - P0) / W) ** 2)
    plant.set_dynamics(f=-x + 0.5*x_tau + c*x, B=1 + 0.2*ca.sin(x))
    plant.set_output(g=x)
    x_d = 0.5*ca.sin(t)
    return symilc.Problem(plant, reference=x_d, horizon=2.0, sample_time=0.02, delay_bounds=(0.04, 0.08),
                          delay=0.06, x0=[0.0], desired_state=x_d, gain=[[0.3]])
