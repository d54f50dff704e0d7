"""Matrix norms of (7) and (6), their parsing, and left inverses of B(t): a leaf every layer may import.

``parse_norm`` turns the user's 2 / 1 / "inf" into a float; ``matrix_norms`` evaluates induced norms of a
stack of matrices (2 x 2 blocks in closed form); ``left_inverse`` gives B^+ and the range projector Itilde.
"""

from __future__ import annotations

import math

import numpy as np

from symilc.errors import SymilcValueError

NORMS = {"2": 2.0, "2.0": 2.0, "1": 1.0, "1.0": 1.0, "inf": math.inf}
# sigma_max of a real 2 x 2 matrix [[a, b], [c, d]] is (|z1| + |z2|) / 2 with (z1, z2) = Z_2X2 @ (a, b, c, d)
Z_2X2 = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, -1.0, 1.0, 0.0], [1.0, 0.0, 0.0, -1.0], [0.0, 1.0, 1.0, 0.0]])


def parse_norm(norm) -> float:
    """The norm of (7) and (6): 2 (spectral), 1 or inf, also as the strings '2', '1', 'inf'; 2.0, 1.0 or inf."""
    text = str(norm).strip().lower()
    if isinstance(norm, bool) or text not in NORMS:
        raise SymilcValueError("norm", f"{norm!r} is not supported", "use 2 (spectral, the default), 1 or inf")
    return NORMS[text]


def matrix_norms(M: np.ndarray, norm: float) -> np.ndarray:
    """Induced norms of a stack of matrices (..., a, b), vectorized; 2 x 2 blocks in closed form: real,
    sigma_max of [[a, b], [c, d]] is (|(a + d, c - b)| + |(a - d, b + c)|) / 2; complex, sigma_max^2 is the
    larger eigenvalue of M^H M = [[p, q], [q*, s]]: (p + s) / 2 + hypot((p - s) / 2, |q|) (no cancellation)."""
    M = np.asarray(M)
    a, b = M.shape[-2:]
    if norm == 1:
        return np.abs(M).sum(axis=-2).max(axis=-1)
    if math.isinf(norm):
        return np.abs(M).sum(axis=-1).max(axis=-1)
    if a == b == 2 and not np.iscomplexobj(M):
        z = M.reshape(M.shape[:-2] + (4,)) @ Z_2X2.T
        return 0.5 * (np.hypot(z[..., 0], z[..., 1]) + np.hypot(z[..., 2], z[..., 3]))
    if a == b == 2:
        power = np.abs(M) ** 2
        p, s_ = power[..., 0, 0] + power[..., 1, 0], power[..., 0, 1] + power[..., 1, 1]
        q = np.abs(np.conj(M[..., 0, 0]) * M[..., 0, 1] + np.conj(M[..., 1, 0]) * M[..., 1, 1])
        return np.sqrt(0.5 * (p + s_) + np.hypot(0.5 * (p - s_), q))
    if min(a, b) == 1:
        return np.linalg.norm(M.reshape(M.shape[:-2] + (-1,)), axis=-1)
    return np.linalg.svd(M, compute_uv=False)[..., 0]


def left_inverse(B, timepts=None, field: str = "plant.B") -> tuple[np.ndarray, np.ndarray]:
    """(B^+, Itilde) of a stack (..., n, m) of matrices of full column rank: B^+ = (B^T B)^{-1} B^T and the
    range projector Itilde = B B^+. A square B is solved directly (B^+ = B^{-1} by LU, Itilde = I); otherwise
    one reduced QR (B = Q R: B^+ = R^{-1} Q^T, Itilde = Q Q^T). Neither forms the normal equations, whose
    condition number is cond(B)^2.

    Raises a SymilcValueError naming ``field`` (and the time, from ``timepts``) when some B has cond(B) > 1e6.
    """
    B = np.asarray(B, dtype=float)
    n, m = B.shape[-2:]
    sv = np.linalg.svd(B, compute_uv=False).reshape(-1, m)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(sv[:, -1] > 0, sv[:, 0] / sv[:, -1], np.inf)
    if not np.all(cond <= 1e6):
        k = int(np.argmax(np.where(np.isfinite(cond), cond, np.inf)))
        where = "" if timepts is None else f" near t = {np.asarray(timepts, dtype=float).reshape(-1)[k]:.4g}"
        raise SymilcValueError(field, f"B(t) loses column rank{where} (cond(B) = {cond[k]:.3g})",
                               "give a B(t) of full column rank m on [0, T] (Assumption 3)")
    if n == m:
        eye = np.broadcast_to(np.eye(n), B.shape)
        return np.linalg.solve(B, eye), eye.copy()
    Q, R = np.linalg.qr(B)
    Qt = np.swapaxes(Q, -1, -2)
    return np.linalg.solve(R, Qt), Q @ Qt
