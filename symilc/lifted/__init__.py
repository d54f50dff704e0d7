"""Lifted trial-to-trial maps z_{k+1} = M z_k (+ const), z = (x_k(0), u_k samples), and their verdict.

- ``budget``: ``Budget``, every size, product count, tolerance and seed of the numerics below, in one frozen object.
- ``dense``: spectra and certificates of a formed M (diagonal blocks, Gelfand, ||M^k||_2 < 1, eigenvalue 1).
- ``operator``: the same for M as a LinearOperator (ARPACK, the Gram scan, the time-weighted norm).
- ``maps``: ``sampled_map``, building M from the compiled simulator (dense or matrix-free), ``SampledMap``.
- ``decision``: ``MapVerdict``, the one place a map's facts become converges / fixed-point family / diverges /
  unknown, with its rate and evidence.

The public names of each module are importable from ``symilc.lifted``.
"""

from __future__ import annotations

import warnings

from symilc.lifted.budget import Budget, as_budget
from symilc.lifted.decision import (
    Certificate,
    Decision,
    MapFacts,
    MapVerdict,
    NeutralFact,
    RadiusFact,
    beyond_margin,
    clears_margin,
    decide,
    format_rate,
    goal_text,
    largest_radius,
    within_margin,
)
from symilc.lifted.dense import (
    LiftedAnalysis,
    NeutralModes,
    affine_limit,
    analyze,
    block_structure,
    causal_eigenvalues,
    compose_trial_map,
    conditioned_radius,
    contractive_power_of_two,
    first_contractive_power,
    gelfand_estimate,
    irrelevant_coordinates,
    neutral_modes,
    norm2,
    on_one_blas_thread,
    one_blas_thread,
)
from symilc.lifted.maps import (
    METHODS,
    SampledMap,
    law_jacobians,
    operator_sampled_map,
    sampled_map,
    trial_map_operator,
    uses_operator,
)
from symilc.lifted.operator import (
    PowerEstimate,
    Search,
    arpack_radius,
    operator_first_contractive_power,
    operator_norm,
    operator_radius,
    power_estimate,
    restricted_operator,
    time_weight,
    time_weights,
    weighted,
    weighted_contractive_power,
)

__all__ = [
    "METHODS", "Budget", "Certificate", "Decision", "LiftedAnalysis", "MapFacts", "MapVerdict", "NeutralFact",
    "NeutralModes", "PowerEstimate", "RadiusFact", "SampledMap", "Search", "affine_limit", "analyze", "arpack_radius",
    "as_budget", "beyond_margin", "block_structure", "causal_eigenvalues", "clears_margin", "compose_trial_map",
    "conditioned_radius", "contractive_power_of_two", "decide", "format_rate", "goal_text",
    "first_contractive_power", "gelfand_estimate", "irrelevant_coordinates", "largest_radius", "law_jacobians",
    "neutral_modes", "norm2", "on_one_blas_thread", "one_blas_thread", "operator_first_contractive_power", "operator_norm",
    "operator_radius", "operator_sampled_map",
    "power_estimate", "restricted_operator", "sampled_map", "time_weight", "time_weights", "trial_map_operator",
    "uses_operator", "weighted", "weighted_contractive_power", "within_margin",
]

# the module globals these names were before the Budget: read-only aliases of its defaults
_DEPRECATED = {
    "OPERATOR_SIZE": "operator_size", "PRODUCT_BUDGET": "certificate_products", "SAMPLE_PRODUCTS": "sample_products",
    "MAX_PRODUCTS": "max_products", "RADIUS_BUDGET": "radius_products", "RATE_BUDGET": "rate_products",
    "RADIUS_TOL": "radius_tol", "CONFIRM_STEPS": "confirm_steps", "DECAYED": "decayed",
    "GRAM_VECTORS": "gram_vectors", "GRAM_TOLS": "gram_tols", "WEIGHT_SPANS": "weight_spans",
    "WEIGHT_PROBE": "weight_probe",
}


def certificate_budget(N: int) -> int:
    """Deprecated: ``Budget().certificate_budget(N)``."""
    warnings.warn("symilc.lifted.certificate_budget is deprecated: use Budget().certificate_budget(N)",
                  DeprecationWarning, stacklevel=2)
    return Budget().certificate_budget(N)


def __getattr__(name: str):
    if name in _DEPRECATED:
        warnings.warn(f"symilc.lifted.{name} is deprecated: use symilc.Budget().{_DEPRECATED[name]} (pass a Budget "
                      "to verify / sampled_map to change it)", DeprecationWarning, stacklevel=2)
        return getattr(Budget(), _DEPRECATED[name])
    if name == "NEUTRAL_TOL":
        warnings.warn("symilc.lifted.NEUTRAL_TOL is deprecated: use the neutral_* fields of symilc.Budget",
                      DeprecationWarning, stacklevel=2)
        b = Budget()
        return {"rank": b.neutral_rank, "pairing": b.neutral_pairing, "visible": b.neutral_visible,
                "drift": b.neutral_drift, "trigger": b.neutral_trigger}
    raise AttributeError(f"module 'symilc.lifted' has no attribute {name!r}")
