"""``MapVerdict``: the one place a sampled map's facts become a decision, a rate and the sentence that says so.

Each map yields typed facts (``MapFacts``): its radius with the method that produced it and whether it is the
radius itself (``RadiusFact.trusted``; a power-iteration estimate is not: a far-from-normal map grows for hundreds
of products before it contracts), the certificate of convergence or None (``Certificate``), the eigenvalue-1
structure (``NeutralFact``) and, for a worst-case law, its error-norm bound. ``decide`` maps them, purely, to a
frozen ``MapVerdict``; every consumer (verify's rows and JSON, the report, learn's hint, studies, law comparisons)
reads that object.

The decision table (first matching row wins):

==========================================  ==================  =====================================
facts                                       decision            rate
==========================================  ==================  =====================================
worst-case law, sup norm <= 1 - margin      converges           the norm bound
worst-case law, sup norm > 1 - margin       unknown             the norm bound
a certificate                               converges           the radius
eigenvalue 1 Jordan or drift                diverges            the radius
eigenvalue 1 semisimple, the                fixed-point family  the other eigenvalues' radius
other eigenvalues certified
... other radius >= 1 + margin, trusted     diverges            the other eigenvalues' radius
... otherwise                               unknown             the other eigenvalues' radius
radius >= 1 + margin, trusted               diverges            the radius
otherwise                                   unknown             the radius
==========================================  ==================  =====================================

``margin`` is ``MapFacts.margin`` (``Budget.certificate_margin``): the error of the computed map. A certificate
exists only where its bound clears 1 by it (||M^k||_2 <= (1 - margin)^k: the rate is at most 1 - margin), so a rate
within the margin of 1 is never "converges" by certificate, and never "diverges" either: such a map is neutral, and
the eigenvalue-1 analysis (``NeutralFact``) decides it, or it is "unknown".

"Trusted" is decided where a radius is made: a block-triangular map's radius is the largest of its diagonal blocks'
(``largest_radius``), trusted only when every block is trusted or proved below the largest (or the largest, trusted,
is >= 1 and proves divergence alone).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from enum import StrEnum


class Decision(StrEnum):
    """What the sampled map says about the loop near x_d."""

    CONVERGES = "converges"
    FIXED_POINT_FAMILY = "fixed-point family"
    DIVERGES = "diverges"
    UNKNOWN = "unknown"

    def __str__(self) -> str:
        return self.value


def split_near_one(value: float, digits: int = 4) -> tuple[str, float] | None:
    """("-" or "+", |value - 1|) when ``value`` differs from 1 but rounds to 1 at ``digits`` significant digits, else
    None: the one rule by which every rendering (verify's table and sentences, the report) writes such a value as
    "1 - 6.1e-16" instead of a "1" that reads as neither below nor above 1."""
    if not math.isfinite(value) or value == 1.0 or f"{value:.{digits}g}" != "1":
        return None
    return ("-", 1.0 - value) if value < 1.0 else ("+", value - 1.0)


def format_rate(value: float, digits: int = 4) -> str:
    """``value`` with ``digits`` significant digits, "1 - d" / "1 + d" where that would round it to 1
    (``split_near_one``), "not computed" when it is not finite."""
    if not math.isfinite(value):
        return "not computed"
    near = split_near_one(value, digits)
    return f"{value:.{digits}g}" if near is None else f"1 {near[0]} {near[1]:.2g}"


def clears_margin(bound: float, margin: float) -> bool:
    """Whether a contraction bound certifies: below 1 and at most 1 - ``margin`` (``Budget.certificate_margin``, the
    computed map's own error)."""
    return bound < 1.0 and bound <= 1.0 - margin


def beyond_margin(value: float, margin: float) -> bool:
    """Whether a rate is above 1 by more than ``margin`` (``Budget.certificate_margin``): only then does it show
    growth; within the margin of 1 rounding cannot tell it from 1."""
    return value >= 1.0 + margin


def within_margin(value: float, margin: float) -> bool:
    """Whether ``value`` is within ``margin`` of 1, where rounding cannot tell it from 1: neither ``clears_margin``
    nor ``beyond_margin``."""
    return abs(value - 1.0) < margin


def goal_text(margin: float, k) -> str:
    """The bound a certificate at power ``k`` clears: "1" (no margin), "1 - m" (k = 1) or "(1 - m)^k"."""
    if not margin:
        return "1"
    return f"1 - {margin:.2g}" if k == 1 else f"(1 - {margin:.2g})^{k}"


RADIUS_METHODS = ("diagonal blocks", "gelfand", "arpack", "power iteration", "norm bound", "error norm")


@dataclass(frozen=True)
class RadiusFact:
    """A spectral radius, the ``method`` that produced it (one of ``RADIUS_METHODS``) and whether it is the radius
    itself (``trusted``: it may then decide "diverges") or an estimate; ``note``: why an estimate stands, and
    on which operator (e.g. the weighted map W M W^-1) it was computed; ``bound``: a proved upper bound on the
    radius where one is known (||A^k||_2^(1/k) of a certificate), which lets an estimate be outranked
    (``largest_radius``)."""

    value: float
    method: str
    trusted: bool
    note: str = ""
    bound: float | None = None

    def __post_init__(self):
        if self.method not in RADIUS_METHODS:
            raise ValueError(f"RadiusFact.method {self.method!r} is not one of {RADIUS_METHODS}")

    def __iter__(self):
        """Deprecated: arpack_radius's old result, unpacked as (radius, source text)."""
        warnings.warn("unpacking a RadiusFact as (radius, source) is deprecated: read its fields .value, .method, "
                      ".trusted, .note", DeprecationWarning, stacklevel=2)
        return iter((self.value, self._source()))

    def _source(self) -> str:
        """The old source text: the method, with the note in parentheses."""
        return f"{self.method} ({self.note})" if self.note else self.method

    def describe(self) -> str:
        what = "radius" if self.trusted else "estimate of the radius"
        return f"{what} {format_rate(self.value)} ({self.method}{'; ' + self.note if self.note else ''})"


def largest_radius(parts, names=None) -> RadiusFact:
    """The radius of a map whose spectrum is the union of its ``parts``' spectra (a block-triangular map's diagonal
    blocks): the largest part's value; trusted only when that part is trusted and every other part is trusted too or
    proved below it (its ``bound``). An estimate below a trusted value is no proof: the estimate may be low (a power
    iteration on a far-from-normal block reads a transient), so the largest value is then an estimate too, unless
    it is >= 1: a trusted part >= 1 proves divergence alone (the map's radius is at least that part's).
    ``names`` (one per part) name the parts in the note of such an estimate."""
    parts = list(parts)
    if not parts:
        raise ValueError("largest_radius needs at least one part")
    names = [f"part {i + 1}" for i in range(len(parts))] if names is None else list(names)
    order = max(range(len(parts)), key=lambda i: parts[i].value)
    top = parts[order]
    open_ = [i for i, p in enumerate(parts) if i != order and not p.trusted
             and (p.bound is None or not top.trusted or p.bound > top.value)]
    if top.trusted and open_ and top.value < 1.0:
        why = "; ".join(f"{names[i]}: {parts[i].describe()}, not proved below it" for i in open_)
        note = f"{names[order]}'s {top.value:.6g} ({top.method}) is the largest value; {why}"
        return RadiusFact(top.value, top.method, False, f"{top.note}; {note}" if top.note else note, top.bound)
    if top.trusted and open_:
        return replace(top, note=f"{top.note}; at least" if top.note else "at least: other parts are estimates")
    if top.trusted or len(parts) == 1:
        return top
    return replace(top, note=f"{names[order]}: {top.note}" if top.note else names[order])


CERTIFICATE_KINDS = ("2-norm", "weighted 2-norm", "diagonal blocks", "error norm")


@dataclass(frozen=True)
class Certificate:
    """Proof of convergence: ``kind`` "2-norm" (||M^k||_2 < 1), "weighted 2-norm" (||W M^k W^-1||_2 < 1,
    W = e^(-``weight`` t)), "diagonal blocks" (a block-lower-triangular map: its formed x0 block certified and its
    u block by ||(W) Auu^k (W^-1)||_2 < 1, so every eigenvalue is below 1) or "error norm" (a worst-case law's
    sup ||I - J K||_Qe < 1, k = 1); ``norm`` the bound
    (None where only "< 1" was decided); ``first``: k is the first such power; ``margin``: the bound is at most
    (1 - margin)^k (``Budget.certificate_margin``: the computed map's own error), not merely below 1."""

    kind: str
    k: int
    norm: float | None = None
    weight: float = 0.0
    first: bool = False
    margin: float = 0.0

    def __post_init__(self):
        if self.kind not in CERTIFICATE_KINDS:
            raise ValueError(f"Certificate.kind {self.kind!r} is not one of {CERTIFICATE_KINDS}")

    def describe(self, name: str = "M") -> str:
        def bound(k) -> str:
            goal = goal_text(self.margin, k)
            return f"< {goal}" if self.norm is None else f"<= {format_rate(self.norm, 6)} < {goal}"

        if self.kind == "error norm":
            return f"sup ||I - J K||_Qe {bound(1)}"
        if self.kind == "diagonal blocks":
            weight = f"W A_uu^{self.k} W^-1, lambda = {self.weight:.4g} /s" if self.weight else f"A_uu^{self.k}"
            return (f"both diagonal blocks of the block-triangular {name}: the x0 block formed, ||{weight}||_2 "
                    f"{bound(self.k)}")
        if self.kind == "weighted 2-norm":
            return (f"||W {name}^{self.k} W^-1||_2 {bound(self.k)}, W = diag(e^(-lambda t)), lambda = "
                    f"{self.weight:.4g} /s" + ("" if self.first else " (not necessarily the first k)"))
        return (f"||{name}^k||_2 {bound('k')} from k = {self.k}" if self.first else
                f"||{name}^{self.k}||_2 {bound(self.k)} (not necessarily the first k)")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "k": self.k, "norm": self.norm, "weight": self.weight, "first": self.first,
                "margin": self.margin}


NEUTRAL_KINDS = ("fixed-point family", "jordan", "drift")


@dataclass(frozen=True)
class NeutralFact:
    """Eigenvalue 1 of the map: ``kind`` (one of ``NEUTRAL_KINDS``), ``geometric`` eigenvectors, ``visible`` in e;
    for a semisimple 1 the radius of the other eigenvalues (``rest``) and their certificate (``rest_certificate``)."""

    kind: str
    geometric: int
    visible: bool
    rest: RadiusFact | None = None
    rest_certificate: Certificate | None = None

    def __post_init__(self):
        if self.kind not in NEUTRAL_KINDS:
            raise ValueError(f"NeutralFact.kind {self.kind!r} is not one of {NEUTRAL_KINDS}")


@dataclass(frozen=True)
class MapFacts:
    """What one sampled map showed: its ``radius``, a ``certificate`` or None, the ``neutral`` modes or None and,
    for a worst-case law (``by_norm``), the bound ``error_norm`` that alone decides; ``margin``: the computed map's
    own error (``Budget.certificate_margin``), within which of 1 neither a bound nor a radius decides."""

    radius: RadiusFact
    certificate: Certificate | None = None
    neutral: NeutralFact | None = None
    error_norm: float | None = None
    by_norm: bool = False
    margin: float = 0.0


@dataclass(frozen=True)
class MapVerdict:
    """The decision of one sampled map, its predicted asymptotic ``rate`` and the ``evidence`` in words."""

    decision: Decision
    rate: float
    evidence: str
    facts: MapFacts

    @property
    def converges(self) -> bool:
        """Converges (to x_d's point, or to a point of the fixed-point family)."""
        return self.decision in (Decision.CONVERGES, Decision.FIXED_POINT_FAMILY)

    @property
    def status(self) -> str:
        """A verdict row's status: pass | fail | unknown."""
        return {Decision.DIVERGES: "fail", Decision.UNKNOWN: "unknown"}.get(self.decision, "pass")

    def sentence(self, where: str = "") -> str:
        """One line for people: the decision, the rate and the evidence (``where``: e.g. "at tau = 0.05")."""
        at = f" {where}" if where else ""
        return f"{self.decision.value}{at}: rate {format_rate(self.rate)}; {self.evidence}"

    def to_dict(self) -> dict:
        f = self.facts
        return {"decision": self.decision.value, "rate": None if not math.isfinite(self.rate) else self.rate,
                "radius": {"value": f.radius.value, "method": f.radius.method, "trusted": f.radius.trusted},
                "margin": f.margin,
                "certificate": None if f.certificate is None else f.certificate.to_dict(),
                "neutral": None if f.neutral is None else {
                    "kind": f.neutral.kind, "geometric": f.neutral.geometric, "visible": f.neutral.visible,
                    "rest_radius": None if f.neutral.rest is None else f.neutral.rest.value,
                    "rest_certificate": (None if f.neutral.rest_certificate is None else
                                         f.neutral.rest_certificate.to_dict())},
                "evidence": self.evidence}


def decide(facts: MapFacts) -> MapVerdict:
    """The decision table of this module's docstring, applied to ``facts``."""
    radius, cert, neutral, margin = facts.radius, facts.certificate, facts.neutral, facts.margin
    within = f", within the margin {margin:.2g} of 1 (the computed map's own error): neutral" if margin else ""
    if facts.by_norm:
        bound = facts.error_norm
        if clears_margin(bound, margin):
            return MapVerdict(Decision.CONVERGES, bound, f"worst-case bound sup ||I - J K||_Qe = {format_rate(bound)} "
                              f"< {goal_text(margin, 1)}", facts)
        near = within if within_margin(bound, margin) else ""
        return MapVerdict(Decision.UNKNOWN, bound, f"worst-case bound sup ||I - J K||_Qe = {format_rate(bound)} "
                          f"{'>= 1' if bound >= 1 else '> ' + goal_text(margin, 1)}{near}: a sufficient bound, not a "
                          "sign of divergence", facts)
    if cert is not None:
        return MapVerdict(Decision.CONVERGES, radius.value, f"certified by {cert.describe()}; {radius.describe()}",
                          facts)
    if neutral is not None:
        if neutral.kind == "jordan":
            return MapVerdict(Decision.DIVERGES, radius.value, "eigenvalue 1 in a Jordan block: slow divergence",
                              facts)
        if neutral.kind == "drift":
            return MapVerdict(Decision.DIVERGES, radius.value, "eigenvalue 1 semisimple, but the affine term pushes "
                              "the iterates along it: drift", facts)
        rest = neutral.rest
        seen = "seen by e: the limit depends on x_1(0)" if neutral.visible else "invisible in e"
        head = f"eigenvalue 1 semisimple ({neutral.geometric} eigenvector(s), {seen}): a family of fixed points"
        if neutral.rest_certificate is not None:
            return MapVerdict(Decision.FIXED_POINT_FAMILY, rest.value, f"{head}; the other eigenvalues: "
                              f"{rest.describe()}, certified by {neutral.rest_certificate.describe('R')}", facts)
        if rest is not None and rest.trusted and beyond_margin(rest.value, margin):
            return MapVerdict(Decision.DIVERGES, rest.value, f"{head}; but the other eigenvalues: {rest.describe()} "
                              ">= 1", facts)
        return MapVerdict(Decision.UNKNOWN, rest.value if rest is not None else radius.value,
                          f"{head}; the other eigenvalues are not certified"
                          + (f" ({rest.describe()}{within if within_margin(rest.value, margin) else ''})"
                             if rest is not None else ""), facts)
    if radius.trusted and beyond_margin(radius.value, margin):
        return MapVerdict(Decision.DIVERGES, radius.value, f"{radius.describe()} >= 1", facts)
    near = within + ", and no eigenvalue 1 was split off" if within_margin(radius.value, margin) else ""
    return MapVerdict(Decision.UNKNOWN, radius.value, f"{radius.describe()}, no certificate{near}", facts)
