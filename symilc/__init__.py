"""symilc: iterative learning control for nonlinear systems with an uncertain state delay."""

from symilc.errors import SymilcError, SymilcTypeError, SymilcValueError
from symilc.gain import Gain, as_gain
from symilc.plant import Plant
from symilc.problem import Problem, load_problem
from symilc.synthesize import SynthesisResult, synthesize

__all__ = ["Gain", "as_gain", "Plant", "Problem", "load_problem", "SymilcError", "SymilcTypeError", "SymilcValueError",
           "SynthesisResult", "synthesize"]
