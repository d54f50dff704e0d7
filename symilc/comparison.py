"""The laws side by side: ``compare_laws`` runs and certifies symilc's laws on one problem (``LawComparison``).

It sits above the laws it compares (``symilc.laws``, ``symilc.model_laws``), the learning loop and the
sampled maps; it decides nothing of its own: every law's certificate is its sampled map's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from symilc.desired import desired_trajectory, resample
from symilc.errors import SymilcValueError
from symilc.gain import typed_gain
from symilc.inverse_law import InverseLaw
from symilc.laws import DTypeLaw, PaperLaw
from symilc.learning import learn
from symilc.lifted import sampled_map
from symilc.model_free import ModelFreeLaw
from symilc.model_laws import GradientLaw, NewtonLaw, NormOptimalLaw
from symilc.problem import check_problem
from symilc.simulation import simulate
from symilc.verification import scenario_design, worst_scenario


@dataclass
class LawComparison:
    """The laws side by side on one problem at its true delay: ``error_sup[j]`` per iteration of law ``names[j]``,
    its certificate (``verdicts[j]``: the sampled maps' ``MapVerdict`` at each of ``scenarios``, (delay, parameters)
    pairs in increasing order; ``radius[j]`` the worst of their rates, attained at ``worst[j]`` (delay, parameters),
    and for model-based laws the worst ||I - J K||_Qe), or ``learnable`` False and ``message`` when the first trial
    already leaves any model's reach. ``delays``: the delays of ``scenarios``; ``where``: the parameter points in
    words.
    ``experiments[j]`` counts the trials law j ran on the plant: its iterations plus the extra experiments of a law
    that measures its gradient (the model-free law's two per update)."""

    names: list
    error_sup: list
    radius: list
    error_norm: list
    messages: list
    delays: list
    first_sup: float
    learnable: bool
    message: str
    verdicts: list = field(default_factory=list)
    experiments: list | None = None
    scenarios: list = field(default_factory=list)
    worst: list = field(default_factory=list)
    where: str = ""

    def to_dict(self) -> dict:
        return {"names": self.names, "error_sup": [np.asarray(e).tolist() for e in self.error_sup],
                "radius": self.radius, "error_norm": self.error_norm, "messages": self.messages,
                "decisions": [[v.decision.value for v in row] for row in self.verdicts], "delays": self.delays,
                "scenarios": [{"delay": tau, "parameters": list(pt)} for tau, pt in self.scenarios],
                "worst": [None if w is None else {"delay": w[0], "parameters": list(w[1])} for w in self.worst],
                "where": self.where, "first_sup": self.first_sup, "learnable": self.learnable,
                "message": self.message, "experiments": self.experiments}


UNLEARNABLE = 1e10   # a first trial whose error reaches this is far outside any linearization


def compare_laws(problem, gain=None, q_filter=10.0, iterations: int = 300, model_iterations: int = 15,
                 scenarios=None) -> LawComparison:
    """The paper's law with and without Q (cutoff ``q_filter`` rad/s), the D-type law (all with ``gain``, when
    there is one), the norm-optimal and Newton laws, the inverse-model law (gamma 0.5, the same Q) and, for
    plants with as many inputs as outputs, the model-free law (step 1 / ||G||^2 of the model's lifted G along
    x_d: monotone for the exact model), each learning ``iterations`` (model-based and model-free:
    ``model_iterations``) trials at the problem's delay and nominal parameters with its w, v, and certified by
    the sampled map along x_d at every scenario: tau1, mid, tau2 at each of verify's design points over the
    parameter box (``verification.scenario_design``: the nominal point and the vertices, or beyond
    ``Budget.max_vertices`` its sample of the box), plus ``scenarios``, further (delay, parameters) pairs
    (``symilc report --laws`` adds the verification's worst scenario, so the row of the law verify judged has
    verify's rate). When the first trial diverges or its error reaches 1e10, no law is run.
    """
    p = check_problem(problem)
    points = _scenarios(p, scenarios)
    delays = sorted({tau for tau, _ in points})
    first = simulate(p, p.u0)
    first_sup = float(np.max(np.abs(p.reference_samples() - first.y))) if first.success else float("inf")
    if not first.success or not first_sup < UNLEARNABLE:
        what = first.message if not first.success else f"its error reaches sup|e| = {first_sup:.3g}"
        return LawComparison([], [], [], [], [], delays, first_sup, False,
                             f"no law can learn this task: the first trial (u_1, x_1(0)) already diverges ({what}); "
                             "a model-based law would have to linearize along that trajectory, and the paper's law "
                             "acts on the same error")
    gain = None if gain is None and p.gain is None else typed_gain(gain, p)
    laws = []
    if gain is not None:
        laws += [("paper (5)+(6)", lambda: PaperLaw(p, gain), iterations),
                 (f"paper with Q ({q_filter:g} rad/s)", lambda: PaperLaw(p, gain, q_filter=q_filter), iterations),
                 ("D-type", lambda: DTypeLaw(p, gain), iterations)]
    laws += [("norm-optimal (J along x_d)", lambda: NormOptimalLaw(p), model_iterations),
             ("Newton (J along the last trial)", lambda: NewtonLaw(p), model_iterations),
             (f"inverse model (gamma 0.5, Q {q_filter:g} rad/s)", lambda: InverseLaw(p, q_filter=q_filter),
              model_iterations)]
    if p.plant.m == p.plant.r:
        laws.append(("model-free (step 1/||G||^2)", lambda: ModelFreeLaw(p, step=1.0 / GradientLaw(p).norm.bound),
                     model_iterations))
    desired = desired_trajectory(p)
    out = LawComparison([], [], [], [], [], delays, first_sup, True,
                        "" if gain is not None else "the model proposes no gain: the paper's and D-type laws are not run",
                        experiments=[], scenarios=[(tau, list(pt)) for tau, pt in points], where=_where(p, points))
    for name, make, k in laws:
        try:
            law = make()
            run = learn(p, law, iterations=k, progress=False)
            maps = [_map(p, law, desired, tau, pt) for tau, pt in points] if desired.success else []
        except SymilcValueError as exc:
            out.names.append(name)
            out.error_sup.append(np.zeros(0))
            out.radius.append(None)
            out.worst.append(None)
            out.verdicts.append([])
            out.error_norm.append(None)
            out.messages.append(f"not run: {exc}")
            out.experiments.append(0)
            continue
        out.names.append(name)
        out.error_sup.append(run.error_sup)
        top = worst_scenario(list(range(len(maps))), lambda j: np.nan_to_num(maps[j].verdict.rate, nan=-np.inf),
                             lambda j: points[j]) if maps else None   # verify's tie rule: the scenario it names
        out.radius.append(None if top is None else maps[top].verdict.rate)
        out.worst.append(None if top is None else (points[top][0], list(points[top][1])))
        out.verdicts.append([m.verdict for m in maps])
        norms = [m.error_norm for m in maps if m.error_norm is not None]
        out.error_norm.append(max(norms) if norms else None)
        out.messages.append(run.message)
        out.experiments.append(int(run.metadata.get("experiments", run.error_sup.size)))
    return out


def _scenarios(p, extra) -> list[tuple[float, tuple[float, ...]]]:
    """The (delay, parameters) pairs every law is certified at (see ``compare_laws``), sorted, without repeats."""
    tau1, tau2 = p.delay_bounds
    design, _ = scenario_design(p.plant)
    out = {(float(tau), tuple(float(v) for v in pt)) for tau in (tau1, 0.5 * (tau1 + tau2), tau2) for pt in design}
    n_p = len(p.plant.parameters)
    for item in extra or ():
        try:
            tau, pt = item
            pt = tuple(float(v) for v in np.ravel(np.asarray(pt, dtype=float)))
        except (TypeError, ValueError) as exc:
            raise SymilcValueError("scenarios", f"holds {item!r}", "give (delay, parameters) pairs") from exc
        if len(pt) != n_p:
            raise SymilcValueError("scenarios", f"holds {len(pt)} parameter values for {n_p} parameters",
                                   f"give {n_p} per scenario")
        out.add((float(p.check_delay(tau, "scenarios")), pt))
    return sorted(out)


def _map(p, law, desired, tau, pt):
    """The law's sampled map at delay ``tau`` and parameters ``pt`` along x_d (as verify builds it)."""
    params = np.array(pt) if pt else None
    return sampled_map(p, law, tau, resample(p, desired, p.timepts, tau, params=params), params=params)


def _where(p, points) -> str:
    """The parameter points of ``points`` in words ("" without parameters)."""
    names = [q.name for q in p.plant.parameters]
    if not names:
        return ""
    pts = sorted({pt for _, pt in points})
    return "; ".join(", ".join(f"{nm} = {v:.4g}" for nm, v in zip(names, pt, strict=True)) for pt in pts)
