"""``make demo``: the report of every shipped model and the paper's Figures 1-4, reproduced, in reports/."""

from pathlib import Path

import symilc
import symilc.shipped
from symilc.report import report_model
from symilc.reproduce import reproduce_seed

# Report options per shipped model. The well-posed model and the state-dependent gain run the paper's law with
# the zero-phase Q-filter (Butterworth(4); 10 and 15 rad/s) that verify names as their cure; the others run the
# law as printed.
REPORT_OPTIONS = {"wellposed_example": {"q_filter": 10.0}, "state_dependent_gain": {"q_filter": 15.0}}

# The models the paper's law (5)+(6) does not apply to (the servo and the nonlinear plant: relative degree two; the
# discrete-time plant) are reported with the norm-optimal law verify certifies for them (`symilc verify MODEL --law
# noilc --weights ... --fixed-x0`, docs/guide/plants.md): the servo with the peer's weights (rho = 1e-5,
# lambda = 1e-4); the nonlinear relative-degree-two plant, which has no x_d, along the law's own fixed point.
REPORT_LAWS = {
    "double_mass_servo": lambda problem: symilc.NormOptimalLaw(problem, Qe=1.0, R=1e-4, S=1e-5, initial_state=False),
    "discrete_delay": lambda problem: symilc.NormOptimalLaw(problem, Qe=1.0, R=0.05, initial_state=False),
    "relative_degree_two": lambda problem: symilc.NormOptimalLaw(problem, R=1e-11, initial_state=False),
}


def report_options(name: str, problem) -> dict:
    """The keyword arguments of ``report_model`` for the shipped model ``name`` (its ``problem``)."""
    law = REPORT_LAWS.get(name)
    return {"law": law(problem)} if law is not None else REPORT_OPTIONS.get(name, {})


def main() -> None:
    out = Path("reports")
    out.mkdir(exist_ok=True)
    for name in symilc.shipped.names():
        problem = symilc.load_problem(name)
        print(problem)
        written = report_model(problem, out / f"{name}.pdf", **report_options(name, problem))
        print(f"  {written.message}")
    summary = reproduce_seed(out, progress=False)
    print(f"the paper's Figures 1-4 and the well-posed runs: {len(summary['figures'])} figures, "
          f"{out / 'reproduce_seed.json'}")


if __name__ == "__main__":
    main()
