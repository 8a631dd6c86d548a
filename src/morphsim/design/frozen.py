"""The frozen-point H-infinity design, the deployed route: one two-step LMI per grid node.

At every node of a (lambda, xi) grid, :func:`frozen_design` solves (1) min gamma subject to the
dual bounded-real LMI, the pole region and the gain cap, then (2) the smallest gain bound at the
backed-off gamma (:class:`_FrozenProblem`, compiled once per process with cvxpy parameters).
A node takes the fastest decay bound of ``settings.decays`` that is feasible, and its gain is
checked independently of its LMIs (poles and the Hamiltonian-bisection H-infinity norm); the
optional :func:`refine_gain` lowers that norm by a local search. The nodes are independent and
are shared out over spawned worker processes with one solver thread each
(:data:`SOLVER_THREAD_ENV`), so the gains do not depend on the number of workers. K(p) between
the nodes is their bilinear interpolation (:meth:`FrozenDesign.gain_at`), the same arithmetic
as the laws' scheduling (:func:`morphsim.util.bilinear`).

The settings, the scaling and the LMI building blocks are those of
:mod:`morphsim.design.synthesis`.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass, replace

import cvxpy as cp
import numpy as np

from morphsim.design.synthesis import (
    Scaling,
    SynthesisError,
    SynthesisSettings,
    _bounded_real,
    _gain_bound,
    _he,
    _lmi_margin,
    _region,
    _solve,
)
from morphsim.records import value_equality
from morphsim.util import bilinear, grid_position

__all__ = [
    "SOLVER_THREAD_ENV",
    "FrozenDesign",
    "NodeResult",
    "NodeSolution",
    "frozen_design",
    "node_region",
    "refine_gain",
]


@value_equality
@dataclass(frozen=True)
class NodeSolution:
    """The gain of one frozen (A, B) and how it was found (physical units)."""

    gamma_min: float  # step 1: the smallest gamma under the pole region and the gain cap
    gamma: float  # step 2 ran at this gamma (backed off from gamma_min)
    kappa: float  # scaled gain bound of the deployed solution
    K: np.ndarray  # (2, 7)
    lmi_margin: float  # smallest relative eigenvalue margin of the solved LMIs
    gain_minimized: bool  # False where step 2 broke down and step 1's solution is kept
    decay: float  # the decay bound (1/s) the node met: the setting or one of its fallbacks
    verified_norm: float = math.nan  # H-inf norm w -> z of A + B K, independent of the LMIs
    refined: bool = False  # K comes from refine_gain, not from the LMI


class _FrozenProblem:
    """The two-step LMI at one frozen (A, B), compiled once with cvxpy parameters (DPP)."""

    def __init__(self, settings: SynthesisSettings, disk: bool = False) -> None:
        self.settings = settings
        self.scale = Scaling.of(settings)
        n, m = 7, 2
        B2s, Cs = self.scale.performance(settings)
        nw, nz = B2s.shape[1], 2
        self.A = cp.Parameter((n, n))
        self.B = cp.Parameter((n, m))
        self.decay = cp.Parameter(nonneg=True)
        self.gamma_fixed = cp.Parameter(nonneg=True)
        self.Q = cp.Variable((n, n), symmetric=True)
        self.Y = cp.Variable((m, n))
        self.gamma = cp.Variable()
        self.kappa = cp.Variable()
        M = self.A @ self.Q + self.B @ self.Y

        def constraints(gamma):
            L = _bounded_real(_he(M), B2s, Cs @ self.Q, gamma, nw, nz)
            return [
                self.Q >> np.eye(n),
                L << -settings.lmi_margin * np.eye(n + nw + nz),
                *_region(M, self.Q, settings, decay=self.decay, disk=disk),
                _gain_bound(self.Y, self.kappa, m, n),
            ]

        self.step1 = cp.Problem(
            cp.Minimize(self.gamma),
            [*constraints(self.gamma), self.kappa <= settings.gain_cap],
        )
        self.step2 = cp.Problem(
            cp.Minimize(self.kappa),
            [*constraints(self.gamma_fixed), self.kappa <= settings.gain_cap],
        )

    def _min_gamma(self) -> float | None:
        try:
            _solve(
                self.step1,
                self.settings,
                "frozen: gamma minimization",
                self.settings.gamma_tolerance,
                fallback=False,
            )
        except SynthesisError:
            return None
        return float(self.gamma.value)

    def solve(self, A, B) -> NodeSolution:
        """Both steps at the fastest decay bound of ``settings.decays`` that is feasible.

        The LMI's gamma is only an upper bound (one Q certifies the bounded-real lemma and the
        pole region together; next to the singular curve it is 10-100 times the true norm), so
        a slower decay is taken only where the faster one is infeasible, not to lower gamma;
        the caller verifies the true norm. Raises SynthesisError when no decay is feasible.
        """
        settings = self.settings
        self.A.value, self.B.value = self.scale.plant(A, B)
        for decay in settings.decays:
            self.decay.value = decay
            gamma_min = self._min_gamma()
            if gamma_min is not None:
                break
        else:
            raise SynthesisError(
                f"frozen: no decay bound of {settings.decays} 1/s is feasible with the gain "
                f"cap {settings.gain_cap:g} (scaled); hint: raise gain_cap or add a slower "
                "decay fallback"
            )
        # Step 1's solution, kept in case step 2 breaks down (self.decay stays at this decay).
        Q1, Y1, kappa1 = self.Q.value, self.Y.value, float(self.kappa.value)
        # Back off from gamma*, but never above gamma_max unless the plant forces it.
        gamma_b = min((1.0 + settings.margin) * gamma_min, max(settings.gamma_max, gamma_min))
        self.gamma_fixed.value = gamma_b
        try:
            _solve(
                self.step2,
                settings,
                "frozen: gain minimization",
                settings.solver_tolerance,
                fallback=False,
            )
            Q, Y, kappa = self.Q.value, self.Y.value, float(self.kappa.value)
            margin = _lmi_margin(self.step2.constraints)
            minimized = True
        except SynthesisError:
            # Step 2 can break down numerically where gamma* is barely reachable; step 1's
            # solution satisfies every LMI of step 2 at gamma = gamma*.
            self.Q.value, self.Y.value, self.kappa.value = Q1, Y1, kappa1
            self.gamma.value = gamma_min
            Q, Y, kappa, gamma_b = Q1, Y1, kappa1, gamma_min
            margin = _lmi_margin(self.step1.constraints)
            minimized = False
        return NodeSolution(
            gamma_min=gamma_min,
            gamma=gamma_b,
            kappa=kappa,
            K=self.scale.gain(Y @ np.linalg.inv(Q)),
            lmi_margin=margin,
            gain_minimized=minimized,
            decay=decay,
        )


@value_equality
@dataclass(frozen=True)
class FrozenDesign:
    """Gains designed at every node of a (lambda, xi) grid; K(p) interpolates bilinearly."""

    sweep_grid: np.ndarray
    span_grid: np.ndarray
    K: np.ndarray  # (n1, n2, 2, 7), physical units
    gamma_min: np.ndarray  # (n1, n2)
    gamma: np.ndarray  # (n1, n2), backed off
    kappa: np.ndarray  # (n1, n2), scaled gain bounds
    gain_minimized: np.ndarray  # (n1, n2) bool: False where step 2 broke down
    lmi_margin: float
    solve_seconds: float
    verified_norm: np.ndarray  # (n1, n2) H-inf norm w -> z of each node's loop
    refined: np.ndarray  # (n1, n2) bool: the gain comes from refine_gain, not the LMI
    decay: np.ndarray  # (n1, n2) the decay bound each node met (1/s)

    def gain_at(self, sweep_ratio: float, span_ratio: float) -> np.ndarray:
        """K at (lambda, xi): bilinear between the nodes, clamped to the grid (physical units)."""
        i, s = grid_position(self.sweep_grid, sweep_ratio)
        j, t = grid_position(self.span_grid, span_ratio)
        return bilinear(self.K, i, s, j, t)


#: The node problems of this process: without and with the disk LMI. The disk (|s| <= r, for
#: the sample rate) is inactive at every node of the aircraft's design (largest modulus 109
#: rad/s against 150, docs/controller_design.md), and leaving it out makes a node solve a third
#: cheaper; a node whose loop leaves the disk is solved again with it.
_WORKER: list[_FrozenProblem] = []


def _init_worker(settings: SynthesisSettings) -> None:
    _WORKER[:] = [_FrozenProblem(settings, disk=False), _FrozenProblem(settings, disk=True)]


def node_region(settings: SynthesisSettings, decay: float) -> dict[str, float]:
    """The pole region a node's loop must lie in (the keys of ``verify_closed_loops``)."""
    return {"decay": decay, "radius": settings.disk_radius, "damping": settings.damping}


def _check(A, B, K, settings: SynthesisSettings, decay: float) -> tuple[bool, float]:
    """(closed loop inside the node's pole region, H-inf norm w -> z) of one node.

    The region is checked with a relative slack of 1e-6: the LMIs' strictness margin is
    relative to their scale, so an eigenvalue may sit on the boundary to rounding.
    """
    from morphsim.design.verify import hinf_norm, pole_region_flags

    eig = np.linalg.eigvals(A + B @ K)
    if not eig.real.max() < 0.0:
        return False, math.inf
    region = node_region(settings, decay * (1.0 - 1e-6))
    region["damping"] = settings.damping * (1.0 - 1e-6)
    region["radius"] = settings.disk_radius * (1.0 + 1e-6)
    ok = bool(pole_region_flags(eig[None, :], region)[0])
    try:
        norm = float(hinf_norm(A + B @ K, settings.B2, settings.C)[0])
    except ValueError:
        return False, math.inf
    return ok, norm


def refine_gain(
    A, B, K, settings: SynthesisSettings, decay: float | None = None
) -> tuple[np.ndarray, float]:
    """Lower the true H-infinity norm of ``A + B K`` by a local search on the gain entries.

    The frozen LMI is only sufficient: one Q certifies both the bounded-real lemma and the pole
    region, and next to the singular trim curve it is badly conditioned, so its gamma can be far
    above what a gain achieves. Starting from the LMI gain, Nelder-Mead on the scaled entries
    minimizes the norm from the Hamiltonian bisection (:func:`~morphsim.design.verify.hinf_norm`),
    keeping the poles in the node's region (``decay``, default ``settings.decay``, the disk and
    the damping sector) and the scaled entries within ``gain_cap``. Returns ``(K, norm)``; the
    start if nothing better is found.
    """
    from scipy.optimize import minimize

    from morphsim.design.verify import hinf_norm, pole_region_flags

    scale = Scaling.of(settings)
    Tu_inv = np.diag(1.0 / np.diag(scale.Tu))
    region = node_region(settings, settings.decay if decay is None else decay)

    def physical(x):
        return scale.gain(x.reshape(K.shape))

    def norm(x):
        if np.abs(x).max() > settings.gain_cap:
            return math.inf
        Acl = A + B @ physical(x)
        eig = np.linalg.eigvals(Acl)
        if not pole_region_flags(eig[None, :], region)[0]:
            return math.inf
        return float(hinf_norm(Acl, settings.B2, settings.C)[0])

    x0 = (Tu_inv @ K @ scale.Tx).ravel()
    start = norm(x0)
    if not math.isfinite(start):
        return K, start
    result = minimize(
        norm,
        x0,
        method="Nelder-Mead",
        options={"maxfev": settings.refine_evaluations, "adaptive": True, "fatol": 1e-6},
    )
    if math.isfinite(result.fun) and result.fun < start:
        return physical(result.x), float(result.fun)
    return K, start


def _solve_node(A, B) -> NodeSolution:
    """One node: the LMI gain, checked independently of its LMIs, refined if it misses."""
    settings = _WORKER[0].settings
    node = _WORKER[0].solve(A, B)
    if np.abs(np.linalg.eigvals(A + B @ node.K)).max() > settings.disk_radius:
        node = _WORKER[1].solve(A, B)
    ok, norm = _check(A, B, node.K, settings, node.decay)
    node = replace(node, verified_norm=norm)
    if (
        settings.refine_evaluations
        and (not ok or norm > settings.gamma_max)
        and math.isfinite(norm)
    ):
        K, refined_norm = refine_gain(A, B, node.K, settings, node.decay)
        if refined_norm < norm:
            node = replace(node, K=K, verified_norm=refined_norm, refined=True)
    return node


@dataclass(frozen=True)
class NodeResult:
    """What a worker sends back for one node: its solution, or the message of its failure."""

    index: tuple[int, int]  # (i, j) on the grid
    node: NodeSolution | None = None
    error: str | None = None


def _solve_points(args) -> list[NodeResult]:
    """Solve a batch of ``(index, A, B)`` nodes in a worker; failures come back as messages,
    not exceptions."""
    out = []
    for index, A, B in args:
        try:
            out.append(NodeResult(index=index, node=_solve_node(A, B)))
        except SynthesisError as exc:
            out.append(NodeResult(index=index, error=str(exc)))
    return out


#: Environment of the solver processes: one BLAS and OpenMP thread each, so that a node's
#: solution does not depend on how many workers share the machine (threaded reductions sum in
#: another order) and two workers on two cores do not oversubscribe them.
SOLVER_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "RAYON_NUM_THREADS": "1",
}


@contextlib.contextmanager
def _solver_environment():
    saved = {k: os.environ.get(k) for k in SOLVER_THREAD_ENV}
    os.environ.update(SOLVER_THREAD_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def frozen_design(
    sweep_grid,
    span_grid,
    A_grid,
    B_grid,
    settings: SynthesisSettings | None = None,
    workers: int | None = None,
    progress=None,
) -> FrozenDesign:
    """Solve the two-step LMI at every grid node (A_grid (n1, n2, 7, 7), B_grid (n1, n2, 7, 2)).

    The nodes are independent, so they are shared out over ``workers`` spawned processes
    (default: the machine's cores, at most 2 per the project's machines), each with one BLAS
    thread (:data:`SOLVER_THREAD_ENV`) and the problem compiled once. Every node is solved the
    same way whatever the number of workers, so the gains do not depend on it. A script that
    calls this must do so under ``if __name__ == "__main__":`` (Python's rule for spawned
    processes). ``progress(label, done, total)`` is called as batches of nodes finish.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    settings = settings or SynthesisSettings()
    n1, n2 = A_grid.shape[:2]
    jobs = [((i, j), A_grid[i, j], B_grid[i, j]) for i in range(n1) for j in range(n2)]
    workers = workers or min(os.cpu_count() or 1, 2)
    # Small batches so that progress moves; how nodes are batched does not change any node.
    n_batches = min(len(jobs), workers * 16)
    batches = [jobs[k::n_batches] for k in range(n_batches)]
    t0 = time.perf_counter()
    # spawn, not fork: a forked child inherits the solver's thread pools mid-state and can
    # deadlock once this process has solved anything itself.
    context = multiprocessing.get_context("spawn")
    with (
        _solver_environment(),
        ProcessPoolExecutor(
            workers, mp_context=context, initializer=_init_worker, initargs=(settings,)
        ) as pool,
    ):
        if progress is not None:
            progress("H-infinity nodes", 0, len(jobs))  # the clock of the ETA starts here
        futures = [pool.submit(_solve_points, batch) for batch in batches]
        solved = 0
        for future in as_completed(futures):
            solved += len(future.result())
            if progress is not None:
                progress("H-infinity nodes", solved, len(jobs))
        results = [r for future in futures for r in future.result()]
    nodes: dict[tuple[int, int], NodeSolution] = {}
    for result in results:
        i, j = result.index
        if result.error is not None:
            raise SynthesisError(
                f"at (lambda, xi) = ({sweep_grid[i]:g}, {span_grid[j]:g}): {result.error}"
            )
        nodes[i, j] = result.node

    def table(name, dtype=float):
        return np.array(
            [[getattr(nodes[i, j], name) for j in range(n2)] for i in range(n1)], dtype=dtype
        )

    return FrozenDesign(
        sweep_grid=np.asarray(sweep_grid),
        span_grid=np.asarray(span_grid),
        K=table("K"),
        gamma_min=table("gamma_min"),
        gamma=table("gamma"),
        kappa=table("kappa"),
        gain_minimized=table("gain_minimized", bool),
        lmi_margin=float(min(n.lmi_margin for n in nodes.values())),
        solve_seconds=time.perf_counter() - t0,
        verified_norm=table("verified_norm"),
        refined=table("refined", bool),
        decay=table("decay"),
    )
