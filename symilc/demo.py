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


def main() -> None:
    out = Path("reports")
    out.mkdir(exist_ok=True)
    for name in symilc.shipped.names():
        print(symilc.load_problem(name))
        written = report_model(name, out / f"{name}.pdf", **REPORT_OPTIONS.get(name, {}))
        print(f"  {written.message}")
    summary = reproduce_seed(out, progress=False)
    print(f"the paper's Figures 1-4 and the well-posed runs: {len(summary['figures'])} figures, "
          f"{out / 'reproduce_seed.json'}")


if __name__ == "__main__":
    main()
