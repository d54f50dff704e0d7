"""symilc: iterative learning control for nonlinear systems with an uncertain state delay."""

from symilc.errors import SymilcError, SymilcTypeError, SymilcValueError
from symilc.gain import Gain, as_gain
from symilc.plant import Plant
from symilc.problem import Problem, load_problem
from symilc.simulate import SimulationResult, simulate, simulate_batch

__all__ = [
    "Gain", "as_gain", "Plant", "Problem", "load_problem", "simulate", "simulate_batch", "SimulationResult",
    "SymilcError", "SymilcTypeError", "SymilcValueError",
]
