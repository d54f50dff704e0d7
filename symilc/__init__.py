"""symilc: iterative learning control for nonlinear systems with an uncertain state delay."""

from symilc.errors import SymilcError, SymilcTypeError, SymilcValueError
from symilc.gain import Gain, as_gain
from symilc.plant import Plant
from symilc.problem import Problem, load_problem
from symilc.simulate import SimulationResult, simulate, simulate_batch, simulate_jacobian

__all__ = [
    "Gain", "as_gain", "Plant", "Problem", "load_problem", "simulate", "simulate_batch", "simulate_jacobian",
    "SimulationResult",
    "SymilcError", "SymilcTypeError", "SymilcValueError",
]
