"""symilc: iterative learning control for nonlinear systems with an uncertain state delay."""

from symilc.errors import SymilcError, SymilcTypeError, SymilcValueError
from symilc.plant import Plant
from symilc.problem import Problem, load_problem

__all__ = ["Plant", "Problem", "load_problem", "SymilcError", "SymilcTypeError", "SymilcValueError"]
