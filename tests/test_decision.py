"""The one decision: ``decide`` from a table of typed facts, and the Budget that steers the numerics behind them."""

import dataclasses

import numpy as np
import pytest

import symilc
from symilc.lifted import (
    Budget,
    Certificate,
    Decision,
    MapFacts,
    NeutralFact,
    RadiusFact,
    decide,
    first_contractive_power,
    largest_radius,
)

TRUSTED = RadiusFact(0.8, "arpack", True)
ESTIMATE = RadiusFact(1.011, "power iteration", False, "ARPACK did not converge in 600 products")
CERT = Certificate("weighted 2-norm", 8, 0.76, 2.28)
REST = RadiusFact(0.7, "gelfand", True)
REST_CERT = Certificate("2-norm", 12, None, 0.0, True)

CASES = [   # (facts, decision, rate)
    (MapFacts(TRUSTED, CERT), Decision.CONVERGES, 0.8),
    (MapFacts(ESTIMATE, CERT), Decision.CONVERGES, 1.011),          # a certificate needs no trusted radius
    (MapFacts(RadiusFact(1.2, "arpack", True)), Decision.DIVERGES, 1.2),
    (MapFacts(RadiusFact(1.2, "diagonal blocks", True)), Decision.DIVERGES, 1.2),
    (MapFacts(ESTIMATE), Decision.UNKNOWN, 1.011),                   # an estimate never says "diverges"
    (MapFacts(TRUSTED), Decision.UNKNOWN, 0.8),                      # below 1 but not certified
    (MapFacts(RadiusFact(1.0, "gelfand", True), None, NeutralFact("fixed-point family", 1, False, REST, REST_CERT)),
     Decision.FIXED_POINT_FAMILY, 0.7),
    (MapFacts(RadiusFact(1.0, "gelfand", True), None, NeutralFact("fixed-point family", 1, True, REST, None)),
     Decision.UNKNOWN, 0.7),
    (MapFacts(RadiusFact(1.0, "gelfand", True), None,
              NeutralFact("fixed-point family", 1, False, RadiusFact(1.05, "gelfand", True), None)),
     Decision.DIVERGES, 1.05),
    (MapFacts(RadiusFact(1.0, "gelfand", True), None,
              NeutralFact("fixed-point family", 1, False, RadiusFact(1.05, "power iteration", False), None)),
     Decision.UNKNOWN, 1.05),
    (MapFacts(RadiusFact(1.0, "gelfand", True), None, NeutralFact("jordan", 1, True)), Decision.DIVERGES, 1.0),
    (MapFacts(RadiusFact(1.0, "gelfand", True), None, NeutralFact("drift", 1, True, REST, REST_CERT)),
     Decision.DIVERGES, 1.0),
    (MapFacts(TRUSTED, None, None, 0.9, True), Decision.CONVERGES, 0.9),       # a worst-case law: its bound alone
    (MapFacts(RadiusFact(0.5, "gelfand", True), CERT, None, 1.3, True), Decision.UNKNOWN, 1.3),
]


X0_REST = RadiusFact(0.7854, "diagonal blocks", True)
U_ESTIMATE = RadiusFact(0.63, "power iteration", False, "ARPACK did not converge in 600 products")
U_BOUND = RadiusFact(0.75, "norm bound", False, "||A_uu^16||_2^(1/16)", 0.75)

RADIUS_PARTS = [   # (parts of a block-triangular map's rest radius, value, trusted)
    ((X0_REST, RadiusFact(0.6, "arpack", True)), 0.7854, True),
    ((X0_REST, U_ESTIMATE), 0.7854, False),           # an estimate below a trusted value proves nothing
    ((X0_REST, U_BOUND), 0.7854, True),               # ... a proved bound below it does
    ((X0_REST, RadiusFact(0.63, "power iteration", False, "", 0.8)), 0.7854, False),   # a bound above it does not
    ((U_ESTIMATE, RadiusFact(0.5, "gelfand", True)), 0.63, False),
    ((RadiusFact(1.02, "power iteration", False), X0_REST), 1.02, False),
]


@pytest.mark.parametrize("parts, value, trusted", RADIUS_PARTS)
def test_a_radius_of_parts_is_trusted_only_when_every_part_is_accounted_for(parts, value, trusted):
    combined = largest_radius(parts, ["x0 block", "u block"])
    assert combined.value == pytest.approx(value) and combined.trusted is trusted
    if not trusted and parts[0].trusted:
        assert "not proved below it" in combined.note


@pytest.mark.parametrize("parts, decision", [
    ((RadiusFact(1.05, "diagonal blocks", True), U_ESTIMATE), Decision.DIVERGES),   # the x0 block alone proves it
    ((RadiusFact(1.05, "power iteration", False), X0_REST), Decision.UNKNOWN),
    ((X0_REST, U_ESTIMATE), Decision.UNKNOWN),
])
def test_the_table_reads_the_rest_radius_of_parts(parts, decision):
    """The rest radius of a fixed-point family whose other eigenvalues are not certified decides "diverges" only
    when it is proved >= 1."""
    rest = largest_radius(parts, ["x0 block", "u block"])
    verdict = decide(MapFacts(RadiusFact(1.0, "gelfand", True), None, NeutralFact("fixed-point family", 1, False, rest)))
    assert verdict.decision is decision and verdict.rate == pytest.approx(rest.value)


@pytest.mark.parametrize("facts, decision, rate", CASES)
def test_the_decision_table(facts, decision, rate):
    verdict = decide(facts)
    assert verdict.decision is decision and verdict.rate == pytest.approx(rate)
    assert verdict.status == {Decision.CONVERGES: "pass", Decision.FIXED_POINT_FAMILY: "pass",
                              Decision.DIVERGES: "fail", Decision.UNKNOWN: "unknown"}[decision]
    assert verdict.sentence().startswith(decision.value) and verdict.to_dict()["decision"] == decision.value
    with pytest.raises(dataclasses.FrozenInstanceError):
        verdict.rate = 0.0


def test_facts_reject_unknown_methods_and_kinds():
    with pytest.raises(ValueError, match="method"):
        RadiusFact(0.5, "power iteration (ARPACK did not converge)", False)
    with pytest.raises(ValueError, match="kind"):
        Certificate("lambda-norm", 3)
    with pytest.raises(ValueError, match="kind"):
        NeutralFact("family", 1, False)


def test_the_certificate_message_quotes_the_kmax_that_ran():
    """A dense search that finds nothing says which kmax it searched (the budget), not a fixed number."""
    from symilc.lifted import analyze

    A = np.array([[0.99, 50.0], [0.0, 0.99]])   # ||A^k||_2 >= 1 until k is near 900 (checked by the dense scan)
    assert first_contractive_power(A, 2000) > 300
    short = analyze(A, Budget(kmax=300))
    assert short.first_k is None and short.certificate() == "no k <= 300 with ||M^k||_2 < (1 - 3.5e-09)^k"
    assert analyze(A).certificate_fact.k == first_contractive_power(A, 2000)


def test_budget_is_frozen_checked_and_sizes_the_certificate():
    b = Budget()
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.kmax = 5
    with pytest.raises(symilc.SymilcValueError, match="^budget.max_products: "):
        Budget(max_products=0)
    with pytest.raises(symilc.SymilcValueError, match="^budget.rate_products: "):
        Budget(rate_products=5000)
    with pytest.raises(symilc.SymilcValueError, match="^budget.param_grid: .*at least 2"):
        Budget(param_grid=1)   # the axis grid needs both bounds (one point divided by zero in the search)
    # max(4 000, 6e7 / (N + 1)), at most 40 000: 40 000 at N = 1 000, 29 985 at N = 2 000, 4 000 at N = 20 000
    assert [b.certificate_budget(N) for N in (1000, 2000, 20000)] == [40000, 60_000_000 // 2001, 4000]
    assert Budget(max_products=500).certificate_budget(2000) == 500
    assert b.to_dict()["weight_spans"][0] == 0.0


def test_old_module_globals_are_deprecated_aliases_of_the_budget():
    from symilc import lifted

    with pytest.warns(DeprecationWarning, match="Budget"):
        assert lifted.RATE_BUDGET == Budget().rate_products
    with pytest.warns(DeprecationWarning):
        assert lifted.certificate_budget(2000) == Budget().certificate_budget(2000)


def test_cli_max_products_is_checked(capsys):
    from symilc.cli import main

    assert main(["verify", "linear_delay", "--max-products", "0"]) == 2
    err = capsys.readouterr().err
    assert "--max-products" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_within_the_margin_of_one_nothing_is_decided_by_a_bound_or_a_radius():
    """A rate within Budget.certificate_margin of 1 is neither "converges" (a worst-case bound of 1 - 6e-16) nor
    "diverges" (a trusted radius of 1 + 1e-15): both are the computed map's rounding; outside the margin they decide."""
    from symilc.lifted import format_rate
    from symilc.lifted.decision import split_near_one

    m = Budget().certificate_margin
    near = [MapFacts(RadiusFact(1 - 6e-16, "diagonal blocks", True), margin=m),
            MapFacts(RadiusFact(1 + 1e-15, "diagonal blocks", True), margin=m),
            MapFacts(TRUSTED, None, None, 1 - 6e-16, True, m),
            MapFacts(RadiusFact(1.0, "gelfand", True), None,
                     NeutralFact("fixed-point family", 1, False, RadiusFact(1 + 1e-15, "gelfand", True)), margin=m)]
    for facts in near:
        verdict = decide(facts)
        assert verdict.decision is Decision.UNKNOWN and "within the margin" in verdict.evidence, facts
    assert decide(MapFacts(TRUSTED, None, None, 1 - 1e-3, True, m)).decision is Decision.CONVERGES
    assert decide(MapFacts(RadiusFact(1 + 1e-6, "diagonal blocks", True), margin=m)).decision is Decision.DIVERGES
    # written so that a value next to "< 1" shows its side of 1
    assert split_near_one(1 - 2.0 ** -51) == ("-", 2.0 ** -51) and split_near_one(0.9996) is None
    assert format_rate(1 + 2e-5) == "1 + 2e-05" and format_rate(1.0) == "1" and format_rate(0.5) == "0.5"
    assert decide(MapFacts(TRUSTED, Certificate("2-norm", 3, None, 0.0, True, m))).evidence.startswith(
        "certified by ||M^k||_2 < (1 - 3.5e-09)^k from k = 3")
