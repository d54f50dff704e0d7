"""The double-mass servo of IterativeLearningControl2.jl's tests, built from python-control (``symilc[control]``).

A motor (inertia Jm = 1) drives a load (Jl) through a spring (k = 100) with dampings c0 = c1 = c2 = 1; the
feedback controller C(s) = 10 (1 + 1/s)(s + 1) / (0.02 s + 1) closes the loop on the motor position, and the
learned input a adds to the controller's torque. The reference r (funnysin, held between samples) is a known
input of the closed loop: it enters the controller, and no law may change it. Six states; the motor position
has relative degree two from a. The parameter ``load`` moves the plant from the model (0: Jl = 1) to the
"actual" plant of the tests (1: Jl = 1.5); every matrix is affine in 1 / Jl, so the family is exact.

``problem(outputs=2)`` adds the motor velocity as a second output, its reference the central difference of r.
``problem(location="reference")`` adds a to the reference at the controller's input instead of to its torque
(the peer's ``HeuristicILC(..., :ref)``: y = G_r (r + a)).
"""

import casadi as ca
import control as ct
import numpy as np

import symilc

SAMPLE_TIME = 0.02
HORIZON = 471 * SAMPLE_TIME   # t = 0:0.02:3 pi has 472 samples


def double_mass(Jl: float, outputs: int = 1, Jm=1.0, k=100.0, c0=1.0, c1=1.0, c2=1.0) -> ct.StateSpace:
    """Motor position, motor velocity, load position, load velocity; input the motor torque."""
    A = [[0, 1, 0, 0], [-k / Jm, -(c1 + c0) / Jm, k / Jm, c1 / Jm], [0, 0, 0, 1],
         [k / Jl, c1 / Jl, -k / Jl, -(c1 + c2) / Jl]]
    return ct.ss(A, [[0], [1 / Jm], [0], [0]], np.eye(4)[:outputs], 0, inputs=["torque"],
                 outputs=[f"y{i}" for i in range(outputs)])


LOCATIONS = ("input", "reference")


def closed_loop(Jl: float, outputs: int = 1, location: str = "input") -> ct.StateSpace:
    """Inputs: the learned a, then the references r0 (into the controller) and r1.. (into nothing).

    ``location`` "input" adds a to the controller's torque, "reference" to r0 where the controller reads it.
    """
    if location not in LOCATIONS:
        raise symilc.SymilcValueError("location", f"is {location!r}", f"use one of {', '.join(LOCATIONS)}")
    at_input = location == "input"
    controller = ct.tf([10, 20, 10], [0.02, 1, 0], inputs=["e"], outputs=["u_c"])
    blocks = [double_mass(Jl, outputs), controller,
              ct.summing_junction(inputs=["r0", "-y0"] if at_input else ["r0", "a", "-y0"], output="e"),
              ct.summing_junction(inputs=["u_c", "a"] if at_input else ["u_c"], output="torque")]
    blocks += [ct.ss([], [], [], [[0.0]], inputs=[f"r{i}"], outputs=[f"unused{i}"]) for i in range(1, outputs)]
    refs, ys = [f"r{i}" for i in range(outputs)], [f"y{i}" for i in range(outputs)]
    return ct.interconnect(blocks, inplist=["a", *refs], outlist=ys, inputs=["a", *refs], outputs=ys, check_unused=False)


def funnysin(t):
    s = ca.sin(t)
    return ca.sign(s) * ((ca.fabs(s) + 0.01) ** 0.2 - 0.01 ** 0.2)


def central_difference(t):
    """(r(t + dT) - r(t - dT)) / (2 dT), one-sided at both ends (as the peer's test differentiates r)."""
    dT = SAMPLE_TIME
    return ca.if_else(t < dT / 2, (funnysin(t + dT) - funnysin(t)) / dT,
                      ca.if_else(t > HORIZON - dT / 2, (funnysin(t) - funnysin(t - dT)) / dT,
                                 (funnysin(t + dT) - funnysin(t - dT)) / (2 * dT)))


def problem(outputs: int = 1, location: str = "input") -> symilc.Problem:
    refs = [f"r{i}" for i in range(outputs)]
    name = "double-mass servo" + ("" if outputs == 1 else f", {outputs} outputs")
    plant = symilc.Plant.from_control(closed_loop(1.0, outputs, location), known=refs,
                                      parameters={"load": (closed_loop(1.5, outputs, location), 0.0, (0.0, 1.0))},
                                      name=name + ("" if location == "input" else ", a added to the reference"))
    t = plant.t
    signals = [funnysin(t), central_difference(t)][:outputs]
    return symilc.Problem(plant, reference=ca.vertcat(*signals), horizon=HORIZON, sample_time=SAMPLE_TIME,
                          delay_bounds=(0.0, 0.0), known_inputs=dict(zip(refs, signals, strict=True)))
