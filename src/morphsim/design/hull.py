"""Convex hull manipulation of the TP transformation: SN/NN weights from an enclosing simplex.

After the sum-normalizing rotation of :mod:`morphsim.design.tp`, the rows of a mode's basis are
``n`` points ``X`` in a ``d``-dimensional affine plane. Any simplex enclosing them defines sum-
normalized, non-negative (SN/NN) weighting functions: the barycentric coordinates of the points.
:func:`hull_weights` chooses the simplex by its type.

Hull types and TP Tool
----------------------
``"snnn"``
    The corner simplex ``{x >= min(X), sum(x - min(X)) <= t}`` (smallest such ``t``).  Like TP
    Tool's SNNN it only guarantees SN and NN; it is loose and basis dependent.
``"minvol"``
    A minimum-volume enclosing simplex.  With the weights written as ``w = G x + g`` (last weight
    ``1 - sum``) the volume is ``1 / (d! |det G|)``.  Stage 1 is the MVES iteration (Chan, Chi,
    Huang & Ma, IEEE TSP 2009) from the SNNN simplex: ``det`` is linear in one row, so
    maximizing ``|det|`` over one row subject to NN of all ``n_k`` points is a linear program
    (solved twice, max and min, the larger magnitude wins).  We use every pair of weights
    (vertices ``i, j`` slide along their common edge, ``w_i + w_j`` fixed), of which MVES's
    "row ``i`` against the last weight" is the subset ``j = r``.  The volume never increases;
    sweeps stop when one shrinks it by less than ``hull_rtol``.  Such block-coordinate steps
    can stall on this non-smooth problem short of a local minimum (on our test curves they stop
    5-15 % above it), so stage 2 polishes jointly: SLSQP on ``-log|det G|`` under the same
    linear NN constraints, to a KKT point.  The problem is non-convex, so this is a local
    minimum; on the tests (and 40 random restarts on real LPV data) it was also the best one
    found, and for points on a circle it reproduces the exact minimal triangle.  TP Tool's
    ``genhull`` has no minimum-volume type to our knowledge; this is our default tight hull.
``"cno"``
    Close to normal: the smallest of the weighting functions' maxima made as large as possible
    (normal = every maximum is 1).  We alternate (i) fix, for each weight, the grid point where
    it is largest and (ii) solve one LP over the whole simplex maximizing the smallest of those
    weights (then, with that fixed, their sum), starting from ``"minvol"``.  Each step is feasible
    and the objective never decreases; once it exceeds 1/2 the weight matrix is diagonally
    dominant on those points, so the simplex cannot degenerate.  TP Tool's CNO reaches the same
    property by an iterative normalization heuristic; our hull may be larger than ``"minvol"``
    (that is the trade-off: weights closer to 1 rather than the smallest volume).
TP Tool's IRNO (inverted, relaxed normal) is not implemented.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linprog, minimize

from morphsim.errors import ComputationError

__all__ = ["HULLS", "clean_weights", "hull_weights"]

#: Valid ``hull`` names for :func:`morphsim.design.tp.tp_model`.
HULLS: tuple[str, ...] = ("snnn", "minvol", "cno")

# Simplex-solver tolerances: weights are O(1), so 1e-10 is far below anything that matters and
# far above rounding; residual violations are removed afterwards by an exact affine repair.
_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


def _weights(X: np.ndarray, G: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Barycentric weights ``[G x + g, 1 - sum]`` of the rows of ``X``."""
    Wd = X @ G.T + g
    return np.column_stack([Wd, 1.0 - Wd.sum(axis=1)])


def _nn_repair(X, G, g) -> tuple[np.ndarray, np.ndarray]:
    """Remove LP-tolerance NN violations: ``W -> (W + delta) / (1 + r delta)``, still SN.

    This is the affine map ``W (I + delta 11^T) / (1 + r delta)``, i.e. a slightly larger simplex.
    """
    delta = max(0.0, -float(_weights(X, G, g).min()))
    if delta == 0.0:
        return G, g
    s = 1.0 + (G.shape[0] + 1) * delta
    return G / s, (g + delta) / s


def clean_weights(W: np.ndarray) -> np.ndarray:
    """Clip rounding-level negatives and renormalize rows, so NN holds exactly."""
    if W.min() < -1e-9:
        raise ComputationError(f"internal error: weight {W.min():.3g} < 0 after the hull step")
    W = np.clip(W, 0.0, None)
    return W / W.sum(axis=1, keepdims=True)


def _volume(G: np.ndarray) -> float:
    d = G.shape[0]
    return 1.0 / (math.factorial(d) * abs(float(np.linalg.det(G))))


def hull_weights(X: np.ndarray, hull: str, rtol: float, max_iter: int):
    """SN/NN weights of the points ``X`` (rows), the simplex volume and a convergence record."""
    n, d = X.shape
    if d == 0:  # one weighting function: the constant 1
        return np.ones((n, 1)), 1.0, {}
    G, g = _snnn(X)
    info = {"volume_snnn": _volume(G)}
    if hull in ("minvol", "cno"):
        G, g, info["lp_sweeps"] = _minvol(X, G, g, rtol, max_iter)
        info["volume_lp"] = _volume(G)
        if d > 1:  # for d = 1 the LP already gives the exact [min, max] interval
            G, g, info["polish_iterations"] = _polish(X, G, g, max_iter)
        info["volume_minvol"] = _volume(G)
    if hull == "cno":
        G, g, info["cno_rounds"] = _cno(X, G, g, rtol, max_iter)
    W = _weights(X, G, g)
    info["volume"] = _volume(G)
    info["min_of_max_weight"] = float(W.max(axis=0).min())
    return W, _volume(G), info


def _snnn(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner simplex: ``w_i = (x_i - min x_i) / t``, last weight ``1 - sum``."""
    lo = X.min(axis=0)
    t = float((X - lo).sum(axis=1).max())
    d = X.shape[1]
    return np.eye(d) / t, -lo / t


def _minvol(X, G, g, rtol: float, max_iter: int):
    """Minimum-volume enclosing simplex by cyclic pairwise LP steps (MVES generalized).

    With the full barycentric matrix ``H`` (``w = H [x; 1]``, ``det H = det G``), a step changes
    rows ``i`` and ``j`` keeping ``w_i + w_j`` (hence SN): vertices ``i`` and ``j`` slide along
    their common edge line.  Adding row ``i`` to row ``j`` leaves ``det`` unchanged, so ``det`` is
    linear in the new row ``i`` and the step is an LP.  MVES (Chan et al. 2009) is the subset
    ``j = r``; using every pair lets all edges move and escapes some of its stalls.
    """
    n, d = X.shape
    r = d + 1
    A = np.column_stack([X, np.ones(n)])  # w_i(x_p) = A[p] @ H[i]
    A_ub = np.vstack([-A, A])
    H = np.vstack([np.column_stack([G, g]), np.append(-G.sum(axis=0), 1.0 - g.sum())])
    pairs = [(i, j) for i in range(r) for j in range(i + 1, r)]
    sweeps = 0
    while sweeps < max_iter:
        sweeps += 1
        gain = 1.0
        for i, j in pairs:
            pair_sum = H[i] + H[j]
            M = H.copy()
            M[j] = pair_sum
            # det(H with rows i, j = z, pair_sum - z) / det(H) = z @ inv(M)[:, i]; 1 now.
            c = np.linalg.inv(M)[:, i]
            b_ub = np.concatenate([np.zeros(n), A @ pair_sum])  # 0 <= w_i <= w_i + w_j
            best_ratio, best_z = 1.0, None
            for sign in (1.0, -1.0):
                res = linprog(
                    -sign * c,
                    A_ub=A_ub,
                    b_ub=b_ub,
                    bounds=(None, None),
                    method="highs",
                    options=_LP_OPTIONS,
                )
                if res.status == 0 and abs(c @ res.x) > abs(best_ratio):
                    best_ratio, best_z = float(c @ res.x), res.x
            if best_z is None or abs(best_ratio) <= 1.0 + 1e-12:
                continue
            H_new = H.copy()
            H_new[i], H_new[j] = best_z, pair_sum - best_z
            G_new, g_new = _nn_repair(X, H_new[:d, :d], H_new[:d, d])
            ratio = abs(np.linalg.det(G_new) / np.linalg.det(H[:d, :d]))
            if ratio > 1.0:  # the NN repair could in principle eat a tiny gain
                H = np.vstack(
                    [np.column_stack([G_new, g_new]), np.append(-G_new.sum(0), 1 - g_new.sum())]
                )
                gain *= ratio
        if gain - 1.0 <= rtol:
            break
    return H[:d, :d].copy(), H[:d, d].copy(), sweeps


def _polish(X, G, g, max_iter: int):
    """Joint local refinement of the simplex: SLSQP on ``-log|det G|`` under NN of all points.

    The pairwise LP steps are block-coordinate ascent on a non-smooth problem and can stall
    at a point that is not a local minimum; this smooth problem (linear constraints) is solved
    to a KKT point from there.  Returns ``(G, g, iterations)``; unchanged if nothing better.
    """
    n, d = X.shape
    A = np.column_stack([X, np.ones(n)])
    # Constraints in z = [G | g] (row-major): the first d weights and the last one are >= 0.
    jac = np.vstack([np.kron(np.eye(d), A), -np.tile(A, (1, d))])
    offset = np.concatenate([np.zeros(d * n), np.ones(n)])

    def objective(z):
        Gz = z.reshape(d, d + 1)[:, :d]
        sign, logdet = np.linalg.slogdet(Gz)
        if sign == 0:
            return np.inf, np.zeros_like(z)
        grad = np.column_stack([np.linalg.inv(Gz).T, np.zeros(d)])
        return -logdet, -grad.ravel()

    z0 = np.column_stack([G, g]).ravel()
    res = minimize(
        objective,
        z0,
        jac=True,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda z: jac @ z + offset, "jac": lambda z: jac}],
        options={"maxiter": max_iter, "ftol": 1e-13},
    )
    H = res.x.reshape(d, d + 1)
    G_new, g_new = _nn_repair(X, H[:, :d].copy(), H[:, d].copy())
    if not np.all(np.isfinite(G_new)) or abs(np.linalg.det(G_new)) <= abs(np.linalg.det(G)):
        return G, g, int(res.nit)
    return G_new, g_new, int(res.nit)


def _cno(X, G, g, rtol: float, max_iter: int):
    """Alternating max-min of the weights' maxima (see module docstring), from ``(G, g)``."""
    n, d = X.shape
    r = d + 1
    A = np.column_stack([X, np.ones(n)])
    nz = d * (d + 1)  # variables: rows [G[i], g[i]] stacked, then t
    # NN of the first d weights and of the last one (1 - sum >= 0), for every point.
    nn = np.vstack([-np.kron(np.eye(d), A), np.tile(A, (1, d))])
    nn = np.column_stack([nn, np.zeros(nn.shape[0])])
    nn_b = np.concatenate([np.zeros(d * n), np.ones(n)])

    def score(G, g):
        """(smallest, mean) of the weights' maxima over the points: compared lexicographically."""
        m = _weights(X, G, g).max(axis=0)
        return float(m.min()), float(m.mean())

    def rep_rows(a):
        """Rows giving -w_i(x_{a_i}) (and for the last weight, its sum part) per vertex."""
        rows = np.zeros((r, nz))
        for i in range(d):
            rows[i, i * (d + 1) : (i + 1) * (d + 1)] = -A[a[i]]
        rows[d, :] = np.tile(A[a[d]], d)  # w_last = 1 - (this row) @ z
        return rows

    best = score(G, g)
    rounds = 0
    while rounds < max_iter:
        rounds += 1
        a = _weights(X, G, g).argmax(axis=0)
        rows = rep_rows(a)
        # t <= w_i(x_{a_i}) for every vertex i, i.e. t + rows @ z <= (0 or 1).
        t_rows = np.column_stack([rows, np.ones(r)])
        t_b = np.append(np.zeros(d), 1.0)
        c = np.zeros(nz + 1)
        c[-1] = -1.0
        res = linprog(
            c,
            A_ub=np.vstack([nn, t_rows]),
            b_ub=np.concatenate([nn_b, t_b]),
            bounds=(None, None),
            method="highs",
            options=_LP_OPTIONS,
        )
        if res.status != 0:
            break
        t_star = res.x[-1]
        # Second stage: keep the worst maximum, raise the others (their sum) as far as possible.
        c2 = np.append(rows.sum(axis=0), 0.0)  # minimizing this maximizes the sum of w_i(x_{a_i})
        bounds = [(None, None)] * nz + [(t_star - 1e-9, None)]
        res2 = linprog(
            c2,
            A_ub=np.vstack([nn, t_rows]),
            b_ub=np.concatenate([nn_b, t_b]),
            bounds=bounds,
            method="highs",
            options=_LP_OPTIONS,
        )
        improved = False
        for z in [r_.x for r_ in (res2, res) if r_.status == 0]:
            H = z[:nz].reshape(d, d + 1)
            G_new, g_new = _nn_repair(X, H[:, :d].copy(), H[:, d].copy())
            new = score(G_new, g_new)
            if abs(np.linalg.det(G_new)) < 1e-12 * abs(np.linalg.det(G)):
                continue  # degenerate; impossible once the score exceeds 1/2
            # Lexicographic (worst maximum, then mean maximum), never worse than before.
            if new[0] > best[0] + rtol or (new[0] >= best[0] and new[1] > best[1] + rtol):
                G, g, best, improved = G_new, g_new, new, True
                break
        if not improved:
            break
    return G, g, rounds
