"""One re-plan: the minimax problem of the bound on the controller's model, from a measured
state, by sequential linear programming along the current plan.

The problem is the bound's (:mod:`morphsim.optimal.bound`): the smallest ``s`` with
``|V - V_ref| <= s`` (m/s) and ``|h - h_ref| <= s`` (m) through the rest of the window, the
inputs held over blocks within the actuator limits, ending at the trim of the last shape. On
the model linearized along the current plan (:class:`~morphsim.preview.blocks.BlockModel`)
it is a linear program in the node and input corrections, which Clarabel solves to its
optimum. :func:`converge` repeats it along the corrected plan, each step a Newton step of the
nonlinear problem's optimality conditions, until the nodes join up: from the nominal plan to
a plan of a plant 50 % off in 2 to 6 linear programs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from morphsim.errors import ComputationError, InputError
from morphsim.preview.blocks import BlockModel, BlockPlant
from morphsim.records import value_equality

__all__ = ["Plan", "converge", "minimax_lp", "minimize_last", "sample_states"]

#: Clarabel's tolerances: well below the smallest bound (1e-4 m/s and m). Without iterative
#: refinement of its linear solves: half the time, the same s to 2e-9 on the case-2 programs.
_SETTINGS = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 500,
             "iterative_refinement_enable": False}  # fmt: skip
#: Each variable in units of a typical size (v: rad, %; d: m/s, rad, rad/s, rad, m).
_SCALE_V = np.array((0.01, 1.0))
_SCALE_D = np.array((1.0, 0.01, 0.01, 0.01, 1.0))
#: The outputs the plan bounds: V (index 0, m/s) and h (index 4, m).
OUTPUTS = (0, 4)


@value_equality
@dataclass(frozen=True)
class Plan:
    """A plan from block ``first`` on: the nodes ``x`` (n + 1, 5) at the block starts, the
    held inputs ``u`` (n, 2), the states ``path`` (n, per, 5) after each communication step,
    the model's ``s`` along it (m/s and m), the linear programs solved and their time (s)."""

    first: int
    x: np.ndarray
    u: np.ndarray
    path: np.ndarray
    s: float
    programs: int
    wall_time_s: float


def sample_states(plan) -> np.ndarray:
    """The state a plan (``x`` (n + 1, 5) nodes, ``path`` (n, per, 5)) holds at each of its
    n * per communication steps: its node at a block's start, its path after each step within
    the block (the reference the preview law flies)."""
    return np.concatenate([plan.x[:-1, None], plan.path[:, :-1]], axis=1).reshape(-1, 5)


def _sparse(rows, cols, vals, shape):
    import scipy.sparse as sp

    return sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=shape)  # fmt: skip


def minimize_last(A, b: np.ndarray, n_eq: int, scale: np.ndarray, settings: dict):
    """``min z[-1]`` subject to ``A z = b`` (the first ``n_eq`` rows) and ``A z <= b`` (the
    others), with Clarabel, the variables solved in units of ``scale`` (``A``'s columns are
    multiplied by it; the solution is returned in the original units). Returns ``(z, status,
    iterations, dual objective)``; ``status`` is Clarabel's ("Solved", "AlmostSolved", ...)."""
    import clarabel
    import scipy.sparse as sp

    size = A.shape[1]
    q = np.zeros(size)
    q[-1] = 1.0
    options = clarabel.DefaultSettings()
    options.verbose = False
    for name, value in settings.items():
        setattr(options, name, value)
    cones = [clarabel.ZeroConeT(n_eq), clarabel.NonnegativeConeT(A.shape[0] - n_eq)]
    solver = clarabel.DefaultSolver(sp.csc_matrix((size, size)), q,
                                    sp.csc_matrix(A @ sp.diags(scale)), np.asarray(b, float),
                                    cones, options)  # fmt: skip
    sol = solver.solve()
    status = str(sol.status).split(".")[-1]
    return (np.asarray(sol.x) * scale, status, int(sol.iterations),
            getattr(sol, "obj_val_dual", None))  # fmt: skip


def minimax_lp(
    model: BlockModel,
    x_nodes: np.ndarray,
    u_nodes: np.ndarray,
    x_start: np.ndarray,
    x_end: np.ndarray | None,
    references: tuple[float, float],
    u_low: np.ndarray,
    u_high: np.ndarray,
    every: int = 5,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The linear program along ``model`` (n blocks): returns the input corrections ``v``
    (n, 2), the node corrections ``d`` (n + 1, 5) and ``s``.

    ``x_nodes`` (n + 1, 5) and ``u_nodes`` (n, 2) are the plan ``model`` was linearized
    along; ``x_start`` the state at the first node (the plan is corrected from it) and
    ``x_end`` the state the last node must reach (None: free); ``references`` (V_ref (m/s),
    h_ref (m)); the deviations are bounded at every ``every``-th step of each block and at
    its end. Raises :class:`ComputationError` where Clarabel finds no solution.
    """
    R, PX, PU = model.R, model.PX, model.PU
    n, per = R.shape[:2]
    xn, un = np.asarray(x_nodes, float), np.asarray(u_nodes, float)
    if xn.shape != (n + 1, 5) or un.shape != (n, 2):
        raise InputError(f"nodes {xn.shape} and inputs {un.shape} do not fit {n} blocks")
    iv = lambda j, c: 2 * j + c  # noqa: E731 - variable indices
    i_d = lambda j, c: 2 * n + 5 * j + c  # noqa: E731
    i_s = 2 * n + 5 * (n + 1)
    size = i_s + 1
    rows, cols, vals, rhs = [], [], [], []

    def add(r, c, v):
        rows.append(np.ravel(r))
        cols.append(np.ravel(c))
        vals.append(np.ravel(v).astype(float))

    # equalities: d_0 = x_start - x_0; d_{j+1} - PX d_j - PU v_j = R_j,end - x_{j+1}
    add(np.arange(5), i_d(0, np.arange(5)), np.ones(5))
    rhs.append(np.asarray(x_start, float) - xn[0])
    J, C = np.meshgrid(np.arange(n), np.arange(5), indexing="ij")  # (n, 5): row (j, c)
    r = 5 + 5 * J + C
    add(r, i_d(J + 1, C), np.ones((n, 5)))
    for m in range(5):
        add(r, i_d(J, m), -PX[:, -1, :, m])
    for m in range(2):
        add(r, iv(J, m), -PU[:, -1, :, m])
    rhs.append((R[:, -1] - xn[1:]).ravel())
    n_eq = 5 + 5 * n
    if x_end is not None:
        add(n_eq + np.arange(5), i_d(n, np.arange(5)), np.ones(5))
        rhs.append(np.asarray(x_end, float) - xn[n])
        n_eq += 5
    # inequalities: +-(R + PX d_j + PU v_j - ref) - s <= 0 at the bounded steps
    steps = np.unique(np.r_[np.arange(every - 1, per, every), per - 1])
    row = n_eq
    for out, ref in zip(OUTPUTS, references, strict=True):
        for sign in (1.0, -1.0):
            Jb, Kb = np.meshgrid(np.arange(n), steps, indexing="ij")
            rr = row + np.arange(Jb.size).reshape(Jb.shape)
            for m in range(5):
                add(rr, i_d(Jb, m), sign * PX[Jb, Kb, out, m])
            for m in range(2):
                add(rr, iv(Jb, m), sign * PU[Jb, Kb, out, m])
            add(rr, np.full(Jb.shape, i_s), -np.ones(Jb.shape))
            rhs.append((-sign * (R[Jb, Kb, out] - ref)).ravel())
            row += Jb.size
    # the inputs within their limits
    for c in range(2):
        for sign, limit in ((1.0, np.asarray(u_high)[c] - un[:, c]),
                            (-1.0, un[:, c] - np.asarray(u_low)[c])):  # fmt: skip
            add(row + np.arange(n), iv(np.arange(n), c), np.full(n, sign))
            rhs.append(limit)
            row += n
    scale = np.concatenate([np.tile(_SCALE_V, n), np.tile(_SCALE_D, n + 1), [1.0]])
    A = _sparse(rows, cols, vals, (row, size))
    z, status, _, _ = minimize_last(A, np.concatenate(rhs), n_eq, scale, _SETTINGS)
    if status not in ("Solved", "AlmostSolved"):
        raise ComputationError(f"the re-plan's linear program ended {status}")
    return z[: 2 * n].reshape(n, 2), z[2 * n : i_s].reshape(n + 1, 5), float(z[i_s])


def converge(
    plant: BlockPlant,
    x_nodes: np.ndarray,
    u_nodes: np.ndarray,
    x_start: np.ndarray,
    x_end: np.ndarray | None,
    references: tuple[float, float],
    u_low: np.ndarray,
    u_high: np.ndarray,
    first: int = 0,
    programs: int = 8,
    tolerance: float = 1e-7,
    defect_fraction: float = 1e-2,
) -> Plan:
    """The plan of ``plant`` from block ``first`` on, from ``x_start``: linear programs
    (:func:`minimax_lp`) along the plan ``x_nodes`` (n + 1, 5), ``u_nodes`` (n, 2), each
    along the one before corrected, until the plan is consistent (every block flown from its
    node ends within ``tolerance``, or ``defect_fraction`` of the last program's s, of the
    next node, in units of 1 m/s, 1 m, 0.01 rad and 0.01 rad/s) after at least one program,
    or ``programs`` were solved.

    The programs' s settles within two or three (the minimax is degenerate: many plans reach
    it, and a program may move the nodes among them without changing s), so the stopping
    test is the plan's own consistency, which the flight sees (a defect is a jump of the
    reference), not the size of the last correction. A defect of 1 % of s is a jump of the
    reference the feedback absorbs within the flight's own deviation; 0.1 % took about a
    quarter more programs for the same s to five digits. The model is linearized by forward
    differences (:meth:`~morphsim.preview.blocks.BlockPlant.linearize`; within 1e-6 of the
    central ones, half the lanes)."""
    wall = time.perf_counter()
    xn, un = np.array(x_nodes, float), np.array(u_nodes, float)
    low, high = np.asarray(u_low, float), np.asarray(u_high, float)
    solved, s_lp = 0, math.inf
    while True:
        model = plant.linearize(xn[:-1], un, first, central=False)
        defect = np.max(np.abs(model.R[:, -1] - xn[1:]) / _SCALE_D)
        if solved >= 1 and defect <= max(tolerance, defect_fraction * s_lp):
            break
        if solved == programs:
            break
        v, d, s_lp = minimax_lp(model, xn, un, x_start, x_end, references, low, high)
        xn, un = xn + d, np.clip(un + v, low, high)
        solved += 1
    path = model.R
    refs = np.array(references)
    s = float(np.max(np.abs(path[:, :, OUTPUTS] - refs)))
    return Plan(first, xn, un, path, s, solved, time.perf_counter() - wall)
