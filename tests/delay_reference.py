"""An independent reference for delay systems: scipy's DOP853 (or, for stiff plants, Radau) by the method of steps.

Integration restarts at every breakpoint t_i + j tau (j = 0..3) -- the sample times, where a held
input jumps, and their echoes through the delay -- and x(t - tau) comes from the dense output of
the pieces already solved (before t = 0 the history: x(0), or a given function; the pieces that end
at or before t = tau read it up to t - tau = 0, the later ones read the solution from x(0)). Also the well-posed model
(the shipped wellposed_example) written out in numpy, independently of its CasADi file.
"""

import numpy as np
from scipy.integrate import solve_ivp

_SOLVED: dict = {}


def solve_delay_reference(rhs, x0, u_samples, timepts, tau, hold="zoh", echoes=3, rtol=1e-13, atol=1e-13,
                          cache=True, history=None, method="DOP853"):
    """x at ``timepts`` for x' = rhs(t, x, x(t - tau), u(t)), u held between samples, by scipy's ``method``.

    With ``cache`` a solve is kept for the session under everything it depends on (``rhs`` by identity), so
    the tests that hold several builds against one reference pay for it once; a benchmark timing the solve
    passes ``cache=False``. ``history(t)`` gives x for t < 0 (default x0)."""
    arrays = [np.asarray(a, dtype=float) for a in (x0, u_samples, timepts)]
    if not cache:
        return _solve(rhs, *arrays, float(tau), hold, echoes, rtol, atol, history, method)
    key = (rhs, *((a.shape, a.tobytes()) for a in arrays), float(tau), hold, echoes, rtol, atol, history, method)
    if key not in _SOLVED:
        _SOLVED[key] = _solve(rhs, *arrays, float(tau), hold, echoes, rtol, atol, history, method)
    return _SOLVED[key].copy()


def _solve(rhs, x0, u_samples, timepts, tau, hold, echoes, rtol, atol, history, method):
    dT = timepts[1] - timepts[0]
    T = timepts[-1]
    breaks = {float(t) for t in timepts}
    for j in range(1, echoes + 1):
        breaks |= {float(t + j * tau) for t in timepts if t + j * tau < T}
    breaks = np.array(sorted(breaks))
    breaks = breaks[np.concatenate([[True], np.diff(breaks) > 1e-13])]
    if tau > 0:  # pieces no longer than tau, so x(t - tau) always lies in a finished piece
        split = [np.linspace(a, b, int(np.ceil((b - a) / tau)) + 1)[:-1] for a, b in zip(breaks[:-1], breaks[1:])]
        breaks = np.append(np.concatenate(split), breaks[-1])
    pieces = []  # (t_start, t_end, dense solution)

    def past(s, before_tau=False):
        if s < 0 or (s == 0 and before_tau):
            return np.asarray(x0 if history is None else history(s), dtype=float)
        if s <= 0:
            return np.asarray(x0, dtype=float)
        for a, b, sol in reversed(pieces):
            if a - 1e-15 <= s <= b + 1e-15:
                return sol(min(max(s, a), b))
        raise RuntimeError(f"no piece holds t = {s}")

    def u_of(t, t_left):
        i = min(int(round(t_left / dT)), len(timepts) - 2) if hold == "zoh" else None
        if hold == "zoh":
            return u_samples[i]
        k = min(int(np.floor(t / dT + 1e-12)), len(timepts) - 2)
        lam = (t - timepts[k]) / dT
        return (1 - lam) * u_samples[k] + lam * u_samples[k + 1]

    x = np.asarray(x0, dtype=float)
    for a, b in zip(breaks[:-1], breaks[1:]):
        t_left = timepts[min(int(np.floor(a / dT + 1e-9)), len(timepts) - 2)]
        before = a < tau - 1e-13
        sol = solve_ivp(lambda t, z: rhs(t, z, past(t - tau, before), u_of(t, t_left)), (a, b), x,
                        method=method, rtol=rtol, atol=atol, dense_output=True)
        pieces.append((a, b, sol.sol))
        x = sol.y[:, -1]
    return np.array([past(t) if t > 0 else np.asarray(x0, float) for t in timepts])


def wellposed_rhs(t, x, xt, u, disturbances=True):
    """x' of the well-posed model in numpy: f(x, x(t - tau)) + B(t) u + w(t)."""
    B = np.array([[2 + np.sin(0.5 * t), 1], [-0.5, 1 + 0.5 * np.cos(0.3 * t)]])
    f = np.array([-2 * x[0] + 3 * np.sin(xt[1]), -5 * x[1] + 2 * np.cos(xt[0])])
    w = np.array([0.4, 0.6]) * np.cos(0.1 * np.pi * t)
    return f + B @ u + (w if disturbances else 0)


def wellposed_rhs_undisturbed(t, x, xt, u):
    """``wellposed_rhs`` without w."""
    return wellposed_rhs(t, x, xt, u, False)


def wellposed_output(x, t):
    """y = g(x) + v(t) of the well-posed model, for states x (len(t), 2)."""
    v = np.array([0.1, 0.2])[None] * np.sin(0.1 * np.pi * t)[:, None]
    return np.stack([2 * x[:, 0] + np.sin(x[:, 1]), x[:, 1] + 0.5 * np.cos(x[:, 0])], axis=1) + v


def seed_rhs(t, x, xt, u):
    """x' of the paper's Section 4 example (the shipped seed_example) in numpy: f(x, x(t - tau)) + B(t) u + w(t)."""
    B = np.array([[2 * t + 1, t**2], [1 - t, 1]])
    f = np.array([2 * x[0] + 3 * np.sin(xt[1]), 5 * x[1] + 2 * np.cos(xt[0])])
    return f + B @ u + np.array([0.4, 0.6]) * np.cos(0.1 * np.pi * t)
