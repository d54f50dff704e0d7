"""What a learning law offers its callers besides ``update``: one small, typed capability protocol.

Every law maps trial k to trial k+1 with ``update(u_k, y_k, x0_k) -> (u_{k+1}, x_{k+1}(0))``. The
verifier, the law comparison and the studies need more from some laws (a transpose for the matrix-free
path, an affine twin for a certificate, ...), and they ask for it here, never by probing attributes:
a symilc law declares its ``capabilities``; any other object with an ``update`` method (a user's law)
offers ``update`` alone, and the callers then take its Jacobians from basis vectors on the dense path.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LawCapabilities:
    """The optional parts of the law protocol a law implements.

    Attributes
    ----------
    transpose : bool
        ``linear_update(du, dy, dx0)`` and ``linear_update_transpose(wu, wx0)`` are exact and O(N): the
        matrix-free verifier may run the law.
    causal : bool
        u_{k+1}[i] reads e_k only up to sample i + 1, so the trial-to-trial map is block-lower-triangular
        (its radius comes from the diagonal blocks, which only the dense path forms).
    program : bool
        ``update`` solves a cone program: its Jacobian depends on the plant it runs on, not on the law alone.
    affine : bool
        ``update`` is affine with Jacobians independent of the point, so a caller may form them once from
        basis vectors and reuse them at every delay and parameter.
    jacobians : bool
        The law gives its own ``jacobians(u, y, x0)`` (layout of ``symilc.lifted.law_jacobians``).
    local : bool
        A model-based law: ``local_law(u, x0, dy_du, dy_dx0)`` returns the affine law its update equals near
        e = 0 on a true plant, with the error-norm certificate ||I - J_true K||_Qe; it has no gain L, so the
        paper's (7) and (6) do not apply to it.
    gain : Gain or None
        The L the law learns with (None: the law uses none).
    q_filter : QFilter or None
        The Q every update applies.
    anticipation : tuple of float or None
        The shifts (tau1, tau2) of the paper's anticipatory law (5), where the frozen-time factor r(w) applies.
    extra_trials : int
        Experiments the law runs on the plant per update besides the trial itself (the model-free law's
        gradient experiments); 0 for a law that learns from the trial alone.
    """

    transpose: bool = False
    causal: bool = False
    program: bool = False
    affine: bool = False
    jacobians: bool = False
    local: bool = False
    gain: object = None
    q_filter: object = None
    anticipation: tuple | None = None
    extra_trials: int = 0


UPDATE_ONLY = LawCapabilities()


def capabilities(law) -> LawCapabilities:
    """The capabilities ``law`` declares (a symilc law), or ``update`` alone (any other object)."""
    declared = getattr(type(law), "capabilities", None)
    return law.capabilities if isinstance(declared, property) else UPDATE_ONLY
