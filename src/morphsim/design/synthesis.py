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
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field, replace

import cvxpy as cp
import numpy as np

DEG = math.pi / 180.0


class SynthesisError(RuntimeError):
    """Infeasible or ill-posed synthesis; the message holds the solver status and a hint."""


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
            raise SynthesisError(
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
                raise SynthesisError(f"{name} = {value!r} must be a finite positive number")
        if not (math.isfinite(self.damping) and 0.0 <= self.damping < 1.0):
            raise SynthesisError(f"damping = {self.damping!r} must lie in [0, 1)")
        fallbacks = tuple(self.decay_fallbacks)
        if (
            not all(math.isfinite(d) and 0 < d for d in fallbacks)
            or list(fallbacks) != sorted(fallbacks, reverse=True)
            or (fallbacks and fallbacks[0] >= self.decay)
        ):
            raise SynthesisError(
                f"decay_fallbacks = {fallbacks!r} must be positive, decreasing and below "
                f"decay = {self.decay!r}"
            )

    @property
    def decays(self) -> tuple[float, ...]:
        """The decay bound and its fallbacks, fastest first (1/s)."""
        return (self.decay, *self.decay_fallbacks)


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


def _two_step(build, settings: SynthesisSettings, route: str):
    """Minimize gamma, then the gain bound at the backed-off gamma; returns the last build."""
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
    seconds = time.perf_counter() - t0
    return variables, constraints, gamma_min, gamma_b, float(kappa.value), statuses, seconds


def _result(route: str, solved, scale: Scaling, design_points: int, vertex_K=None, K=None,
            X_vertices=None, Y_vertices=None) -> SynthesisResult:  # fmt: skip
    """A route's result from its :func:`_two_step` outcome and its gains (physical units)."""
    _, constraints, gamma_min, gamma, kappa, statuses, seconds = solved
    gains = vertex_K if vertex_K is not None else K
    return SynthesisResult(
        route, gamma_min, gamma, kappa,
        math.nan if gains is None else float(np.abs(gains).max()),
        vertex_K, K, X_vertices=X_vertices, Y_vertices=Y_vertices,
        lmi_min_margin=_lmi_margin(constraints), statuses=statuses, solve_seconds=seconds,
        design_points=design_points, scaling=scale,
    )  # fmt: skip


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
        raise SynthesisError(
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
    Q, Y = solved[0]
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
        raise SynthesisError(f"the LFR must be of [A B; C D] (9 x 9); M11 is {M11.shape}")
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
    X, Y = solved[0]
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
    Xv, Yv = solved[0]
    return _result("pdlf", solved, scale, len(points),
                   X_vertices=np.array([x.value for x in Xv]),
                   Y_vertices=np.array([y.value for y in Yv]))  # fmt: skip


# Frozen-point design: one LMI pair per grid point -----------------------------------------------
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
            _solve(self.step1, self.settings, "frozen: gamma minimization",
                   self.settings.gamma_tolerance, fallback=False)  # fmt: skip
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
        chosen = None
        for decay in settings.decays:
            self.decay.value = decay
            gamma = self._min_gamma()
            if gamma is not None:
                chosen = (decay, gamma, self.Q.value, self.Y.value, float(self.kappa.value))
                break
        if chosen is None:
            raise SynthesisError(
                f"frozen: no decay bound of {settings.decays} 1/s is feasible with the gain "
                f"cap {settings.gain_cap:g} (scaled); hint: raise gain_cap or add a slower "
                "decay fallback"
            )
        decay, gamma_min, Q1, Y1, kappa1 = chosen
        self.decay.value = decay
        # Back off from gamma*, but never above gamma_max unless the plant forces it.
        gamma_b = min((1.0 + settings.margin) * gamma_min, max(settings.gamma_max, gamma_min))
        self.gamma_fixed.value = gamma_b
        try:
            _solve(self.step2, settings, "frozen: gain minimization",
                   settings.solver_tolerance, fallback=False)  # fmt: skip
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
        K = self.scale.gain(Y @ np.linalg.inv(Q))
        return NodeSolution(gamma_min, gamma_b, kappa, K, margin, minimized, decay)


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
        return bilinear(self.sweep_grid, self.span_grid, self.K, sweep_ratio, span_ratio)


def bilinear(x_grid, y_grid, table, x: float, y: float):
    """Bilinear interpolation of ``table[i, j, ...]`` at (x, y), clamped to the grid."""
    x = min(max(x, x_grid[0]), x_grid[-1])
    y = min(max(y, y_grid[0]), y_grid[-1])
    i = min(int(np.searchsorted(x_grid, x, side="right")) - 1, len(x_grid) - 2)
    j = min(int(np.searchsorted(y_grid, y, side="right")) - 1, len(y_grid) - 2)
    tx = (x - x_grid[i]) / (x_grid[i + 1] - x_grid[i])
    ty = (y - y_grid[j]) / (y_grid[j + 1] - y_grid[j])
    return (
        (1 - tx) * (1 - ty) * table[i, j]
        + tx * (1 - ty) * table[i + 1, j]
        + (1 - tx) * ty * table[i, j + 1]
        + tx * ty * table[i + 1, j + 1]
    )


#: The node problems of this process: without and with the disk LMI. The disk (|s| <= r, for
#: the sample rate) is inactive at every node of the aircraft's design (largest modulus 26
#: rad/s against 150), and leaving it out makes a node solve a third cheaper; a node whose
#: loop leaves the disk is solved again with it.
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


def refine_gain(A, B, K, settings: SynthesisSettings,
                decay: float | None = None) -> tuple[np.ndarray, float]:  # fmt: skip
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


def _solve_points(args):
    """Solve a batch of nodes in a worker; failures come back as messages, not exceptions."""
    out = []
    for index, A, B in args:
        try:
            out.append((index, _solve_node(A, B), None))
        except SynthesisError as exc:
            out.append((index, None, str(exc)))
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
    for (i, j), node, error in results:
        if error is not None:
            raise SynthesisError(
                f"at (lambda, xi) = ({sweep_grid[i]:g}, {span_grid[j]:g}): {error}"
            )
        nodes[i, j] = node

    def table(name, dtype=float):
        return np.array([[getattr(nodes[i, j], name) for j in range(n2)] for i in range(n1)],
                        dtype=dtype)  # fmt: skip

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
