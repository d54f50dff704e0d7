"""symilc: iterative learning control for nonlinear systems with an uncertain state delay.

A plant is written symbolically in CasADi (``Plant``), with its task (``Problem``: reference y_d(t),
horizon, sample period, delay bounds, first trial), in a model file whose ``problem()`` returns it.
symilc then verifies whether the learning law converges as it runs (``verify``), synthesizes the gain L
of condition (7) (``synthesize``), runs the learning loop on the simulated plant (``learn``,
``learn_sweep``) or trial by trial on a real machine (``next_trial``), and writes a PDF report
(``write_report``, ``run_analyses``).

Quick start::

    import symilc

    problem = symilc.load_problem("wellposed_example")     # a shipped model's name, or a model file
    design = symilc.synthesize(problem, structure="poly:3", scenarios="global")
    verdict = symilc.verify(problem, design.gain, q_filter=10.0)
    print(verdict.verdict)
    run = symilc.learn(problem, symilc.PaperLaw(problem, design.gain, q_filter=10.0))
    print(run.message)

The same from the shell: ``symilc verify MODEL``, ``symilc synthesize MODEL -o gain.json``,
``symilc learn MODEL --gain gain.json``, ``symilc report MODEL --gain gain.json``; ``symilc models`` lists
the shipped models and ``symilc new FILE`` writes a commented model to start from. The documentation
site (``make docs``) has the tutorial, the model-file reference and the API reference.
"""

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
from symilc.qfilter import FirstOrderQFilter, QFilter, make_q_filter
from symilc.report import write_report
from symilc.sensitivities import TrialLinearization, linearize_trial
from symilc.simulation import SimulationResult, simulate, simulate_batch, simulate_jacobian, step_choice
from symilc.stepping import StepChoice, StepPolicy
from symilc.studies import StudyResult, study
from symilc.synthesis import SynthesisResult, synthesize
from symilc.verification import Check, Verdict, verify

__all__ = [
    "Gain", "as_gain", "Plant", "Problem", "load_problem", "simulate", "simulate_batch", "simulate_jacobian",
    "SimulationResult", "StepChoice", "StepPolicy", "step_choice", "TrialLinearization", "linearize_trial",
    "synthesize", "SynthesisResult",
    "SymilcError", "SymilcTypeError", "SymilcValueError", "SymilcAttributeError",
    "DTypeLaw", "LearningLaw", "PaperLaw", "PTypeLaw", "make_law",
    "ModelBasedLaw", "NormOptimalLaw", "NewtonLaw", "GradientLaw", "InverseLaw", "ModelFreeLaw",
    "ILCResult", "SweepResult", "learn", "learn_sweep",
    "QFilter", "FirstOrderQFilter", "make_q_filter", "Trial", "next_trial", "read_trial", "write_experiments", "write_trial",
    "Budget", "Decision", "MapVerdict",
    "Check", "Verdict", "verify", "write_report", "Analysis", "Analyses", "run_analyses", "study", "StudyResult",
]
