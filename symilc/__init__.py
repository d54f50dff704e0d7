"""symilc: iterative learning control for nonlinear systems with an uncertain state delay."""

from symilc.errors import SymilcAttributeError, SymilcError, SymilcTypeError, SymilcValueError
from symilc.experiment import Trial, next_trial, read_trial, write_experiments, write_trial
from symilc.gain import Gain, as_gain
from symilc.inverse_law import InverseLaw
from symilc.laws import DTypeLaw, LearningLaw, PaperLaw, PTypeLaw, make_law
from symilc.learning import ILCResult, SweepResult, learn, learn_sweep
from symilc.lifted import Budget, Decision, MapVerdict
from symilc.model_free import ModelFreeLaw
from symilc.model_laws import GradientLaw, ModelBasedLaw, NewtonLaw, NormOptimalLaw
from symilc.pipeline import Analyses, Analysis, run_analyses
from symilc.plant import Plant
from symilc.problem import Problem, load_problem
from symilc.qfilter import QFilter
from symilc.report import write_report
from symilc.sensitivities import TrialLinearization, linearize_trial
from symilc.simulation import SimulationResult, simulate, simulate_batch, simulate_jacobian
from symilc.studies import StudyResult, study
from symilc.synthesis import SynthesisResult, synthesize
from symilc.verification import Check, Verdict, verify

__all__ = [
    "Gain", "as_gain", "Plant", "Problem", "load_problem", "simulate", "simulate_batch", "simulate_jacobian",
    "SimulationResult", "TrialLinearization", "linearize_trial", "synthesize", "SynthesisResult",
    "SymilcError", "SymilcTypeError", "SymilcValueError", "SymilcAttributeError",
    "DTypeLaw", "LearningLaw", "PaperLaw", "PTypeLaw", "make_law",
    "ModelBasedLaw", "NormOptimalLaw", "NewtonLaw", "GradientLaw", "InverseLaw", "ModelFreeLaw",
    "ILCResult", "SweepResult", "learn", "learn_sweep",
    "QFilter", "Trial", "next_trial", "read_trial", "write_experiments", "write_trial",
    "Budget", "Decision", "MapVerdict",
    "Check", "Verdict", "verify", "write_report", "Analysis", "Analyses", "run_analyses", "study", "StudyResult",
]
