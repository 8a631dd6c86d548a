"""LMI H-infinity state-feedback synthesis for the LPV model (paper Section IV.A), with cvxpy.

Performance channel (eqs. 20-21): ``xdot = A(p) x + B(p) u + B2 w``, ``z = C x`` (the two error
integrals), D = 0. Three routes, each in two steps: minimize gamma, then fix
``gamma_b = min((1 + margin) gamma*, gamma_max)`` and minimize a gain bound:

``pdc``
    Polytopic PDC on the TP vertices, as specified: one ``Q`` for all vertices, ``Y_i = K_i Q``,
    ``Gamma_ii < 0`` and ``Gamma_ij + Gamma_ji < 0`` (i < j), since B depends on p.
``lfr``
    The LFR route of the paper's Theorem 1 / Lemma 3: a constant gain with scaled small-gain
    (D-scaling) multipliers ``S = diag(S_lambda, S_xi)`` on the normalized LFR; robust for
    arbitrarily fast parameter variation.
``pdlf``
    Both need one quadratic Lyapunov function for the whole envelope, which this plant does not
    admit (:func:`common_lyapunov_feasible`). This route keeps the TP structure but lets the
    Lyapunov matrix vary with the weights, ``X(p) = sum_i w_i(p) X_i``, ``Y(p) = sum_i w_i(p) Y_i``,
    ``K(p) = Y(p) X(p)^-1``, and bounds the morphing rates, as the paper's own proof does with
    ``Q(lambda, xi)`` (eqs. 56-60). Its LMIs are imposed on a grid of the TP model with the
    ``-Xdot`` term at the rate-box vertices, and refined where the dense check fails.

Every route scales the states (m/s, deg, deg/s, deg, m, m, m s) and the inputs (deg, %) before
solving and unscales the gains after, confines the frozen closed-loop poles to
``Re(s) <= -decay`` and ``|s| <= disk_radius`` (so a 2 ms controller sample period sees
``|s| T <= 0.3``), and builds every LMI symmetric. cvxpy has no strict inequalities: each LMI
gets a margin, and the solved LMIs' eigenvalues are checked afterwards with numpy.

The deployed route, the two-step LMI at every node of the LPV grid, is in
:mod:`morphsim.design.frozen`; it uses the settings and LMI building blocks of this module.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from morphsim.errors import ComputationError, InputError
from morphsim.records import value_equality
from morphsim.util import DEG

__all__ = [
    "DEG",
    "LmiSolution",
    "Scaling",
    "SynthesisError",
    "SynthesisInputError",
    "SynthesisResult",
    "SynthesisSettings",
    "common_lyapunov_feasible",
    "default_B2",
    "default_C",
    "lfr_small_gain",
    "pdc_common",
    "pdlf",
]


class SynthesisInputError(InputError):
    """Bad synthesis settings or problem data (shapes); the message names the value."""


class SynthesisError(ComputationError):
    """Infeasible or failed synthesis; the message holds the solver status and a hint."""


def default_B2() -> np.ndarray:
    """Gust-like disturbance on dV/dt (1 m/s^2), dalpha/dt (1 deg/s) and dq/dt (1 deg/s^2)."""
    B2 = np.zeros((7, 3))
    B2[0, 0], B2[1, 1], B2[2, 2] = 1.0, DEG, DEG
    return B2


def default_C() -> np.ndarray:
    """z = [int e_V, int e_h], eq. (21)."""
    C = np.zeros((2, 7))
    C[0, 5] = C[1, 6] = 1.0
    return C


@value_equality
@dataclass(frozen=True)
class SynthesisSettings:
    """Choices of the H-infinity synthesis; SI units unless named."""

    B2: np.ndarray = field(default_factory=default_B2)
    C: np.ndarray = field(default_factory=default_C)
    state_scale: tuple[float, ...] = (1.0, DEG, DEG, DEG, 1.0, 1.0, 1.0)
    input_scale: tuple[float, ...] = (DEG, 1.0)
    gamma_max: float = 10.0  # the paper's value
    margin: float = 0.2  # back-off: gamma <= (1 + margin) gamma*
    # 1/s: Re(s) <= -decay. At 0.05 the LMIs parked a 13.8 rad/s pair at Re = -0.05 near
    # (1, 0): it rang for 20 s after the morph and +-10 % aerodynamic perturbations made it
    # unstable (docs/controller_design.md); 0.5 gives every mode a 2 s time constant at most.
    decay: float = 0.5
    #: Slower decay bounds a node falls back to, in order, where the plant does not allow
    #: ``decay`` with the gain cap: next to the singular trim curve the error integrals are
    #: nearly uncontrollable at s = 0, so a bounded gain leaves a slow real pole there.
    decay_fallbacks: tuple[float, ...] = (0.2, 0.05, 0.01, 0.002)
    disk_radius: float = 150.0  # rad/s: |s| <= r
    #: Conic sector: every closed-loop pole has damping ratio -Re(s)/|s| >= damping. The model
    #: has no pitch damping (A33 = 0) and the norm to the error integrals does not ask for any;
    #: without the sector the LMIs parked a 10-18 rad/s pitch pair at damping 0.03-0.05.
    damping: float = 0.35
    #: Bound on the scaled gain (deg per m/s, deg per deg, ... ; Q >= I makes ||K_s|| <= kappa),
    #: one value for every node: next to the singular curve an unbounded LMI gives entries of
    #: 1e5 that the saturated actuators turn into bang-bang limit cycles.
    gain_cap: float = 3000.0
    rate_bounds: tuple[float, float] = (0.2, 0.16)  # |dlambda/dt|, |dxi/dt| (1/s), pdlf only
    lmi_margin: float = 1e-6  # strictness margin, relative to the LMI scale
    solver: str = "CLARABEL"
    # Relative duality gaps of the frozen-point solves (the one-LMI routes use the solver's
    # defaults). gamma* only sets the back-off level, and its infimum is approached with Q
    # growing without bound, so an interior-point method creeps towards it for hundreds of
    # iterations at 1e-8. gamma* to 1 % sets the back-off to 1 %; the second step's solution
    # is what gets deployed, and every node's gain is checked independently of its LMIs.
    gamma_tolerance: float = 1e-2
    solver_tolerance: float = 1e-5
    #: Budget of the local H-inf refinement per node whose verified norm exceeds gamma_max
    #: (0: no refinement). Off by default: with the gain cap, the nodes above gamma_max are the
    #: ones next to the singular curve, where the cap, not the LMI's conservatism, sets the norm.
    refine_evaluations: int = 0

    def __post_init__(self) -> None:
        if np.shape(self.B2)[0] != 7 or np.shape(self.C) != (2, 7):
            raise SynthesisInputError(
                f"B2 must be 7 x nw and C 2 x 7; got {np.shape(self.B2)} and {np.shape(self.C)}"
            )
        for name in (
            "gamma_max",
            "decay",
            "disk_radius",
            "gain_cap",
            "gamma_tolerance",
            "solver_tolerance",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise SynthesisInputError(f"{name} = {value!r} must be a finite positive number")
        if not (math.isfinite(self.damping) and 0.0 <= self.damping < 1.0):
            raise SynthesisInputError(f"damping = {self.damping!r} must lie in [0, 1)")
        fallbacks = tuple(self.decay_fallbacks)
        if (
            not all(math.isfinite(d) and 0 < d for d in fallbacks)
            or list(fallbacks) != sorted(fallbacks, reverse=True)
            or (fallbacks and fallbacks[0] >= self.decay)
        ):
            raise SynthesisInputError(
                f"decay_fallbacks = {fallbacks!r} must be positive, decreasing and below "
                f"decay = {self.decay!r}"
            )

    @property
    def decays(self) -> tuple[float, ...]:
        """The decay bound and its fallbacks, fastest first (1/s)."""
        return (self.decay, *self.decay_fallbacks)


@value_equality
@dataclass(frozen=True)
class Scaling:
    Tx: np.ndarray
    Tu: np.ndarray

    @classmethod
    def of(cls, settings: SynthesisSettings) -> Scaling:
        return cls(np.diag(settings.state_scale), np.diag(settings.input_scale))

    def plant(self, A, B):
        """Scaled ``(Tx^-1 A Tx, Tx^-1 B Tu)``; works on stacks."""
        Ti = np.diag(1.0 / np.diag(self.Tx))
        return Ti @ A @ self.Tx, Ti @ B @ self.Tu

    def gain(self, K_scaled):
        """Physical gain ``Tu K_s Tx^-1``."""
        return self.Tu @ K_scaled @ np.diag(1.0 / np.diag(self.Tx))

    def performance(self, settings: SynthesisSettings) -> tuple[np.ndarray, np.ndarray]:
        """Scaled ``(Tx^-1 B2, C Tx)``: w and z keep their physical units."""
        return np.diag(1.0 / np.diag(self.Tx)) @ settings.B2, settings.C @ self.Tx


@value_equality
@dataclass(frozen=True)
class SynthesisResult:
    """What a route produced. Gains are in physical units (rad, %, SI states)."""

    route: str
    gamma_min: float
    gamma: float
    gain_bound_scaled: float
    max_gain_abs: float
    vertex_K: np.ndarray | None  # (N, 2, 7) for pdc
    K: np.ndarray | None  # (2, 7) for lfr
    X_vertices: np.ndarray | None = None  # (N, 7, 7) scaled, pdlf
    Y_vertices: np.ndarray | None = None  # (N, 2, 7) scaled, pdlf
    lmi_min_margin: float = math.nan
    statuses: dict = field(default_factory=dict)
    solve_seconds: float = 0.0
    design_points: int = 0
    scaling: Scaling | None = None

    def gain_at(self, weights: np.ndarray) -> np.ndarray:
        """K(p) from the flat TP weights at p (physical units)."""
        if self.K is not None:
            return self.K
        if self.vertex_K is not None:
            return np.tensordot(weights, self.vertex_K, 1)
        X = np.tensordot(weights, self.X_vertices, 1)
        Y = np.tensordot(weights, self.Y_vertices, 1)
        return self.scaling.gain(np.linalg.solve(X.T, Y.T).T)


def _sym(M):
    return (M + M.T) / 2


def _he(M):
    return M + M.T


@contextlib.contextmanager
def _quiet_native_output():
    """Silence what solver libraries print from C to the process's stdout (SCS does), so that a
    ``--json`` command still prints one JSON object; Python-level warnings are untouched."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _solver_options(solver: str, tolerance: float | None) -> dict:
    if tolerance is None:
        return {}
    if solver == "CLARABEL":
        return {"tol_gap_abs": tolerance, "tol_gap_rel": tolerance, "tol_feas": 1e-7}
    if solver == "SCS":
        return {"eps": tolerance}
    return {}


def _solve(
    problem: cp.Problem,
    settings: SynthesisSettings,
    what: str,
    tolerance: float | None = None,
    fallback: bool = True,
) -> str:
    """Solve with the chosen solver, then (``fallback``) SCS if it breaks down numerically.

    ``tolerance`` is the relative duality gap asked of the solver (its default when None).
    """
    errors = []
    solvers = (settings.solver, "SCS") if fallback else (settings.solver,)
    for solver in dict.fromkeys(solvers):
        try:
            with _quiet_native_output(), warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": we check
                problem.solve(solver=solver, **_solver_options(solver, tolerance))
        except cp.error.SolverError as exc:
            errors.append(f"{solver}: {exc}")
            continue
        if problem.status in ("optimal", "optimal_inaccurate"):
            return f"{solver}:{problem.status}"
        if problem.status in ("infeasible", "unbounded"):
            break
        errors.append(f"{solver}: status {problem.status}")
    if problem.status in ("infeasible", "infeasible_inaccurate"):
        raise SynthesisError(
            f"{what}: solver status {problem.status!r}; hint: the LMIs have no solution for "
            "these settings (gamma_max too small, pole region too tight, or no common "
            "Lyapunov matrix: see common_lyapunov_feasible)"
        )
    raise SynthesisError(
        f"{what}: no solver succeeded ({'; '.join(errors)}); hint: relax the pole region "
        "(smaller decay, larger disk_radius) or the gain cap, or rescale the states"
    )


def _bounded_real(AQ_BY, B2s, CQ, gamma, nw: int, nz: int):
    """Dual bounded-real LMI block for ``He(AQ + BY)``, symmetric by construction."""
    return _sym(
        cp.bmat(
            [
                [AQ_BY, B2s, CQ.T],
                [B2s.T, -gamma * np.eye(nw), np.zeros((nw, nz))],
                [CQ, np.zeros((nz, nw)), -gamma * np.eye(nz)],
            ]
        )
    )


def _region(M, Q, settings: SynthesisSettings, k: float = 1.0, decay=None, disk: bool = True):
    """Decay, disk and damping-sector LMIs for a closed-loop term M = A Q + B Y (k = 2 for a
    PDC pair); ``decay`` (a number or a cvxpy parameter) defaults to ``settings.decay``;
    ``disk=False`` leaves the disk out (the caller checks it afterwards).

    The sector is Chilali and Gahinet's: with ``theta = arccos(damping)``,
    ``[[sin(theta) He(M), cos(theta) (M - M^T)], [cos(theta) (M^T - M), sin(theta) He(M)]] < 0``
    puts every eigenvalue in ``|Im s| <= -Re(s) tan(theta)``, i.e. damping ratio >= damping.
    """
    n = Q.shape[0]
    decay = settings.decay if decay is None else decay
    margin = settings.lmi_margin
    decay_lmi = _sym(_he(M) + 2 * k * decay * Q)
    disk_lmi = _sym(
        cp.bmat([[-k * settings.disk_radius * Q, M], [M.T, -k * settings.disk_radius * Q]])
    )
    out = [decay_lmi << -margin * np.eye(n)]
    if disk:
        out.append(disk_lmi << -margin * np.eye(2 * n))
    if settings.damping > 0.0:
        cos_t = settings.damping
        sin_t = math.sqrt(1.0 - cos_t**2)
        skew = M - M.T
        sector = _sym(cp.bmat([[sin_t * _he(M), cos_t * skew], [-cos_t * skew, sin_t * _he(M)]]))
        out.append(sector << -margin * np.eye(2 * n))
    return out


def _gain_bound(Y, kappa, m: int, n: int):
    return _sym(cp.bmat([[kappa * np.eye(m), Y], [Y.T, kappa * np.eye(n)]])) >> 0


@dataclass(frozen=True)
class LmiSolution:
    """The outcome of :func:`_two_step`: the solved build of step 2 and both steps' figures."""

    variables: object  # what ``build`` returned as its variables (solved cvxpy objects)
    constraints: list  # step 2's constraints, solved
    gamma_min: float  # step 1: the smallest gamma
    gamma: float  # step 2 ran at this gamma (backed off from gamma_min)
    kappa: float  # step 2: the scaled gain bound
    statuses: dict  # solver status per step
    seconds: float  # wall time of both steps


def _two_step(build, settings: SynthesisSettings, route: str) -> LmiSolution:
    """Minimize gamma, then the gain bound at the backed-off gamma; returns step 2, solved.

    ``build(gamma)`` returns ``(variables, constraints, kappa)`` for a gamma that is a number
    or a cvxpy variable; it is called once per step.
    """
    statuses = {}
    t0 = time.perf_counter()
    gamma = cp.Variable()
    variables, constraints, kappa = build(gamma)
    p1 = cp.Problem(cp.Minimize(gamma), [*constraints, kappa <= settings.gain_cap])
    statuses["min_gamma"] = _solve(p1, settings, f"{route}: gamma minimization")
    gamma_min = float(gamma.value)
    if gamma_min > settings.gamma_max:
        raise SynthesisError(
            f"{route}: the smallest achievable gamma is {gamma_min:.4g} > gamma_max = "
            f"{settings.gamma_max:g}; hint: relax the pole region or the gain cap, or scale B2"
        )
    gamma_b = min((1.0 + settings.margin) * gamma_min, settings.gamma_max)
    variables, constraints, kappa = build(gamma_b)
    p2 = cp.Problem(cp.Minimize(kappa), constraints)
    statuses["min_gain"] = _solve(p2, settings, f"{route}: gain minimization")
    return LmiSolution(
        variables=variables,
        constraints=constraints,
        gamma_min=gamma_min,
        gamma=gamma_b,
        kappa=float(kappa.value),
        statuses=statuses,
        seconds=time.perf_counter() - t0,
    )


def _result(
    route: str,
    solved: LmiSolution,
    scale: Scaling,
    design_points: int,
    vertex_K=None,
    K=None,
    X_vertices=None,
    Y_vertices=None,
) -> SynthesisResult:
    """A route's result from its :func:`_two_step` outcome and its gains (physical units)."""
    gains = vertex_K if vertex_K is not None else K
    return SynthesisResult(
        route=route,
        gamma_min=solved.gamma_min,
        gamma=solved.gamma,
        gain_bound_scaled=solved.kappa,
        max_gain_abs=math.nan if gains is None else float(np.abs(gains).max()),
        vertex_K=vertex_K,
        K=K,
        X_vertices=X_vertices,
        Y_vertices=Y_vertices,
        lmi_min_margin=_lmi_margin(solved.constraints),
        statuses=solved.statuses,
        solve_seconds=solved.seconds,
        design_points=design_points,
        scaling=scale,
    )


def _lmi_margin(constraints) -> float:
    """Smallest eigenvalue of the solved LMIs relative to their largest (>= 0: they hold)."""
    worst = math.inf
    for c in constraints:
        if isinstance(c, cp.constraints.PSD):
            eig = np.linalg.eigvalsh(_sym(np.asarray(c.expr.value)))
            worst = min(worst, float(eig.min() / max(np.abs(eig).max(), 1e-300)))
    return worst


# Route 1: PDC with one Lyapunov matrix ---------------------------------------------------------
def pdc_common(vertex_A, vertex_B, settings: SynthesisSettings | None = None) -> SynthesisResult:
    """Polytopic PDC with a common Q: ``Gamma_ii < 0``, ``Gamma_ij + Gamma_ji < 0``."""
    settings = settings or SynthesisSettings()
    vertex_A, vertex_B = np.asarray(vertex_A, float), np.asarray(vertex_B, float)
    if (
        vertex_A.shape[1:] != (7, 7)
        or vertex_B.shape[1:] != (7, 2)
        or len(vertex_A) != len(vertex_B)
    ):
        raise SynthesisInputError(
            f"vertex shapes {vertex_A.shape} and {vertex_B.shape} do not match (N,7,7), (N,7,2)"
        )
    scale = Scaling.of(settings)
    As, Bs = scale.plant(vertex_A, vertex_B)
    B2s, Cs = scale.performance(settings)
    N, n, m = len(As), 7, 2
    nw, nz = B2s.shape[1], 2

    def build(gamma):
        Q = cp.Variable((n, n), symmetric=True)
        Y = [cp.Variable((m, n)) for _ in range(N)]
        kappa = cp.Variable()
        cons = [Q >> np.eye(n)]
        for i in range(N):
            for j in range(i, N):
                if i == j:
                    M, k = As[i] @ Q + Bs[i] @ Y[i], 1.0
                else:
                    M, k = As[i] @ Q + Bs[i] @ Y[j] + As[j] @ Q + Bs[j] @ Y[i], 2.0
                CQ = k * (Cs @ Q)
                L = _bounded_real(_he(M), k * B2s, CQ, k * gamma, nw, nz)
                cons.append(L << -settings.lmi_margin * np.eye(n + nw + nz))
                cons += _region(M, Q, settings, k)
        cons += [_gain_bound(y, kappa, m, n) for y in Y]
        return (Q, Y), cons, kappa

    solved = _two_step(build, settings, "pdc")
    Q, Y = solved.variables
    Qinv = np.linalg.inv(Q.value)
    K = np.array([scale.gain(y.value @ Qinv) for y in Y])
    return _result("pdc", solved, scale, N, vertex_K=K)


def common_lyapunov_feasible(A_stack, B_stack, settings: SynthesisSettings | None = None) -> str:
    """Whether one Q admits a stabilizing gain at every given (A, B), gains free per point.

    This is necessary for ``pdc`` and ``lfr`` (and for any design with one quadratic
    Lyapunov function). Returns the solver status: ``"optimal"`` (feasible) or
    ``"infeasible"``.
    """
    settings = settings or SynthesisSettings()
    scale = Scaling.of(settings)
    As, Bs = scale.plant(np.asarray(A_stack, float), np.asarray(B_stack, float))
    Q = cp.Variable((7, 7), symmetric=True)
    cons = [Q >> np.eye(7)]
    for A, B in zip(As, Bs, strict=True):
        Y = cp.Variable((2, 7))
        cons.append(_sym(_he(A @ Q + B @ Y)) << -np.eye(7))
    problem = cp.Problem(cp.Minimize(0), cons)
    try:
        problem.solve(solver=settings.solver)
    except cp.error.SolverError:
        problem.solve(solver="SCS")
    return str(problem.status)


# Route 2: LFR, scaled small gain ---------------------------------------------------------------
def lfr_small_gain(
    M11,
    M12,
    M21,
    M22,
    block_sizes,
    settings: SynthesisSettings | None = None,
) -> SynthesisResult:
    """Constant gain K for the normalized LFR of [A B; C D] (|delta_k| <= 1), D-scaled.

    Plant: ``xdot = A0 x + B0 u + Bp p + B2 w``, ``q = Cq x + Dqu u + Dqp p``, ``p = Delta q``,
    ``z = C x``. With ``X = P^-1``, ``Y = K X`` and ``S = diag(S_1, ..., S_N) > 0`` (full blocks,
    commuting with the repeated scalars), the dual scaled bounded-real LMI is linear in
    (X, Y, S, gamma).
    """
    settings = settings or SynthesisSettings()
    n, m = 7, 2
    M11, M12, M21, M22 = (np.asarray(a, float) for a in (M11, M12, M21, M22))
    if M11.shape != (9, 9):
        raise SynthesisInputError(f"the LFR must be of [A B; C D] (9 x 9); M11 is {M11.shape}")
    scale = Scaling.of(settings)
    Ti = np.diag(1.0 / np.diag(scale.Tx))
    A0 = Ti @ M11[:n, :n] @ scale.Tx
    B0 = Ti @ M11[:n, n:] @ scale.Tu
    Bp = Ti @ M12[:n]
    Cq = M21[:, :n] @ scale.Tx
    Dqu = M21[:, n:] @ scale.Tu
    Dqp = M22
    B2s, Cs = scale.performance(settings)
    nq, nw, nz = Dqp.shape[0], B2s.shape[1], 2

    def build(gamma):
        X = cp.Variable((n, n), symmetric=True)
        Y = cp.Variable((m, n))
        blocks = [cp.Variable((s, s), symmetric=True) for s in block_sizes]
        S = cp.bmat(
            [
                [
                    blocks[a] if a == b else np.zeros((block_sizes[a], block_sizes[b]))
                    for b in range(len(blocks))
                ]
                for a in range(len(blocks))
            ]
        )
        kappa = cp.Variable()
        M = A0 @ X + B0 @ Y
        Cqcl = Cq @ X + Dqu @ Y
        L = _sym(
            cp.bmat(
                [
                    [_he(M) + Bp @ S @ Bp.T, Cqcl.T + Bp @ S @ Dqp.T, B2s, X @ Cs.T],
                    [
                        Cqcl + Dqp @ S @ Bp.T,
                        Dqp @ S @ Dqp.T - S,
                        np.zeros((nq, nw)),
                        np.zeros((nq, nz)),
                    ],
                    [B2s.T, np.zeros((nw, nq)), -gamma * np.eye(nw), np.zeros((nw, nz))],
                    [Cs @ X, np.zeros((nz, nq)), np.zeros((nz, nw)), -gamma * np.eye(nz)],
                ]
            )
        )
        cons = [X >> np.eye(n), L << -settings.lmi_margin * np.eye(n + nq + nw + nz)]
        cons += [blk >> settings.lmi_margin * np.eye(blk.shape[0]) for blk in blocks]
        cons += _region(M, X, settings)
        cons.append(_gain_bound(Y, kappa, m, n))
        return (X, Y), cons, kappa

    solved = _two_step(build, settings, "lfr")
    X, Y = solved.variables
    K = scale.gain(Y.value @ np.linalg.inv(X.value))
    return _result("lfr", solved, scale, 1, K=K)


# Route 1b: TP weights as a parameter-dependent Lyapunov function -------------------------------
def pdlf(
    weights_at,
    vertex_A,
    vertex_B,
    design_points: np.ndarray,
    weight_rates_at,
    settings: SynthesisSettings | None = None,
) -> SynthesisResult:
    """``X(p) = sum w_i X_i``, ``Y(p) = sum w_i Y_i`` on a grid of the TP model, rate-bounded.

    Parameters
    ----------
    weights_at : callable
        ``p -> (N,)`` flat TP weights.
    vertex_A, vertex_B : ndarray
        TP vertex systems.
    design_points : ndarray
        ``(n, 2)`` points where the LMIs are imposed.
    weight_rates_at : callable
        ``p -> ((N,), (N,))``: dw/dlambda and dw/dxi at p.
    """
    settings = settings or SynthesisSettings()
    scale = Scaling.of(settings)
    As, Bs = scale.plant(np.asarray(vertex_A, float), np.asarray(vertex_B, float))
    B2s, Cs = scale.performance(settings)
    N, n, m = len(As), 7, 2
    nw, nz = B2s.shape[1], 2
    rho = settings.rate_bounds
    points = np.asarray(design_points, float)

    def build(gamma):
        Xv = [cp.Variable((n, n), symmetric=True) for _ in range(N)]
        Yv = [cp.Variable((m, n)) for _ in range(N)]
        kappa = cp.Variable()
        cons = [x >> np.eye(n) for x in Xv]
        for p in points:
            w = weights_at(p)
            dw_l, dw_x = weight_rates_at(p)
            A = np.tensordot(w, As, 1)
            B = np.tensordot(w, Bs, 1)
            X = sum(wi * x for wi, x in zip(w, Xv, strict=True) if wi > 1e-12)
            Y = sum(wi * y for wi, y in zip(w, Yv, strict=True) if wi > 1e-12)
            M = A @ X + B @ Y
            for sl in (-1.0, 1.0):
                for sx in (-1.0, 1.0):
                    rate = sl * rho[0] * dw_l + sx * rho[1] * dw_x
                    Xdot = sum(r * x for r, x in zip(rate, Xv, strict=True) if abs(r) > 1e-12)
                    L = _bounded_real(_he(M) - Xdot, B2s, Cs @ X, gamma, nw, nz)
                    cons.append(L << -settings.lmi_margin * np.eye(n + nw + nz))
            cons += _region(M, X, settings)
        cons += [_gain_bound(y, kappa, m, n) for y in Yv]
        return (Xv, Yv), cons, kappa

    solved = _two_step(build, settings, "pdlf")
    Xv, Yv = solved.variables
    return _result(
        "pdlf",
        solved,
        scale,
        len(points),
        X_vertices=np.array([x.value for x in Xv]),
        Y_vertices=np.array([y.value for y in Yv]),
    )
