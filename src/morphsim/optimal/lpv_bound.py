"""The physical limit on the LPV plant: the same minimax problem, a linear program.

The LPV plant (:class:`morphsim.aircraft.lpv_plant.LPVStepper`) is affine in the state and the
held controls over every communication step: ``x_{k+1} = x_b + c_k + Phi_k (x_k - x_b) +
Gamma_k (u_k - u_b)`` about any base point ``(x_b, u_b)``. :func:`affine_steps` reads
``c_k``, ``Phi_k`` and ``Gamma_k`` off the FMU's own stepper (one step from the base point and
one per state and control direction), so the model is the one the FMU flies, not a copy of
it. Written in the deviation from the base point, the rounding of ``h ~ 9144 m`` does not
accumulate over 10,000 steps.

With those maps, minimising ``s`` subject to ``|V - V_ref| <= w_V s`` and ``|h - h_ref| <= w_h
s`` at every communication point, the input limits and the end conditions is a linear
program, solved by Clarabel: its optimum is global. Two uses:

* :func:`solve_lpv_bound`, the pinned problem of :mod:`morphsim.optimal.bound` on this plant
  (inputs held for ``hold_s``, trim to trim);
* :func:`lpv_certificate`, a lower bound for *any* controller: inputs free at every
  communication step within the limits, the whole run from its start, no end condition. No
  controller whose inputs are held over the plant's communication steps (every law as a
  scenario runs it) can do better on this plant.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from morphsim.aircraft.lpv_plant import LPVPlantData, LPVStepper
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import InputError
from morphsim.preview.replan import minimize_last
from morphsim.records import value_equality

__all__ = ["AffineSteps", "LPResult", "affine_steps", "solve_lp"]

#: The size of the step in each state and control direction (SI: m/s, rad, rad/s, rad, m;
#: rad, %): large against the rounding of the state, small against the model's domain.
_DIRECTIONS_X = (1.0, 0.01, 0.01, 0.01, 1.0)
_DIRECTIONS_U = (0.01, 1.0)
#: Clarabel's settings: tolerances well below the bounds (1e-4 m/s and m at the least).
_SETTINGS = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 2000}


@value_equality
@dataclass(frozen=True)
class AffineSteps:
    """``n`` communication steps of the plant from ``t0_s`` as affine maps about the base
    point: ``c`` (n, 5), ``Phi`` (n, 5, 5) and ``Gamma`` (n, 5, 2)."""

    t0_s: float
    step_s: float
    x_base: np.ndarray
    u_base: np.ndarray
    c: np.ndarray
    Phi: np.ndarray
    Gamma: np.ndarray

    @property
    def n(self) -> int:
        return len(self.c)

    def fly(self, x0, controls) -> np.ndarray:
        """The states (n + 1, 5) from ``x0`` under ``controls`` (n, 2), held over each step."""
        d = np.asarray(x0, float) - self.x_base
        out = [d]
        for k, u in enumerate(np.asarray(controls, float)):
            d = self.c[k] + self.Phi[k] @ d + self.Gamma[k] @ (u - self.u_base)
            out.append(d)
        return np.array(out) + self.x_base


def affine_steps(
    data: LPVPlantData,
    schedule: MorphingSchedule,
    t0_s: float,
    step_s: float,
    n_steps: int,
    max_substep_s: float = 0.002,
    base: tuple | None = None,
) -> AffineSteps:
    """The affine maps of ``n_steps`` steps of ``step_s`` from ``t0_s`` (module docstring),
    the shape sampled at each step's start as the FMU's master gives it. ``base`` is ``(x_b,
    u_b)``; default the equilibrium at the schedule's first shape."""
    if base is None:
        x_b, u_b = data.point(*schedule.start).equilibrium()
    else:
        x_b, u_b = base
    x_b, u_b = np.asarray(x_b, float), np.asarray(u_b, float)
    stepper = LPVStepper(data, x_b, max_substep_s)
    c, Phi, Gamma = np.empty((n_steps, 5)), np.empty((n_steps, 5, 5)), np.empty((n_steps, 5, 2))
    dx, du = np.diag(_DIRECTIONS_X), np.diag(_DIRECTIONS_U)

    def step(x, u, morph):
        stepper.state = x
        return np.array(stepper.advance(step_s, u[0], u[1], morph))

    for k in range(n_steps):
        morph = schedule(t0_s + k * step_s)
        f0 = step(x_b, u_b, morph)
        c[k] = f0 - x_b
        for i in range(5):
            Phi[k, :, i] = (step(x_b + dx[i], u_b, morph) - f0) / _DIRECTIONS_X[i]
        for j in range(2):
            Gamma[k, :, j] = (step(x_b, u_b + du[j], morph) - f0) / _DIRECTIONS_U[j]
    return AffineSteps(float(t0_s), float(step_s), x_b, u_b, c, Phi, Gamma)


@value_equality
@dataclass(frozen=True)
class LPResult:
    """A solved LP: ``s``, the states (n + 1, 5) and the held controls (n, 2), Clarabel's
    status and its dual objective, a lower bound on ``s`` to its feasibility tolerance."""

    s: float | None
    dual_s: float | None
    status: str
    converged: bool
    x: np.ndarray
    u: np.ndarray
    iterations: int
    wall_time_s: float


def solve_lp(
    steps: AffineSteps,
    x0,
    u_low,
    u_high,
    limits: Sequence[tuple[int, object, float]],
    per: int = 1,
    x_end=None,
) -> LPResult:
    """``min s`` over the inputs, held for ``per`` steps each: ``|x_i - r_i| <= w s`` at the
    n + 1 communication points for each ``(i, r, w)`` of ``limits`` (state index, reference
    (a number or one per point), weight > 0, in the state's SI unit), the inputs within
    ``[u_low, u_high]``, from ``x0`` and (when given) to ``x_end``.

    The pinned bound is ``limits = [(0, V_ref, 1), (4, h_ref, 1)]``."""
    n = steps.n
    if n % per:
        raise InputError(f"{n} steps are not a whole number of input holds of {per} steps")
    for i, _, w in limits:
        if i not in range(5) or not (math.isfinite(w) and w > 0):
            raise InputError(f"limit on state {i!r} with weight {w!r}: need 0..4 and a weight > 0")
    K = n // per
    nx, nu = 5 * (n + 1), 2 * K
    ix = lambda k, i: 5 * k + i  # noqa: E731 - the variable index of state i at point k
    iu = lambda j, i: nx + 2 * j + i  # noqa: E731
    i_s = nx + nu
    rows, cols, vals, b = [], [], [], []

    def row(entries, rhs):
        r = len(b)
        for col, v in entries:
            rows.append(r)
            cols.append(col)
            vals.append(v)
        b.append(rhs)

    # equalities: d_0 = x0 - x_b; d_{k+1} - Phi d_k - Gamma v_j = c_k; d_n = x_end - x_b
    d0 = np.asarray(x0, float) - steps.x_base
    for i in range(5):
        row([(ix(0, i), 1.0)], d0[i])
    for k in range(n):
        j = k // per
        for i in range(5):
            e = [(ix(k + 1, i), 1.0)]
            e += [(ix(k, m), -steps.Phi[k, i, m]) for m in range(5) if steps.Phi[k, i, m]]
            e += [(iu(j, m), -steps.Gamma[k, i, m]) for m in range(2) if steps.Gamma[k, i, m]]
            row(e, steps.c[k, i])
    if x_end is not None:
        dn = np.asarray(x_end, float) - steps.x_base
        for i in range(5):
            row([(ix(n, i), 1.0)], dn[i])
    n_eq = len(b)
    # inequalities (A z <= b): +-(d_i + x_b,i - r_i) - w s <= 0 at every point
    for i, ref, w in limits:
        offset = steps.x_base[i] - np.broadcast_to(np.asarray(ref, float), (n + 1,))
        for k in range(n + 1):
            row([(ix(k, i), 1.0), (i_s, -w)], -offset[k])
            row([(ix(k, i), -1.0), (i_s, -w)], offset[k])
    low = np.asarray(u_low, float) - steps.u_base
    high = np.asarray(u_high, float) - steps.u_base
    for j in range(K):
        for i in range(2):
            row([(iu(j, i), 1.0)], high[i])
            row([(iu(j, i), -1.0)], -low[i])
    size = i_s + 1
    # The variables in units of their scale (a limit's weight, else a typical deviation): a
    # bound of 2e-6 rad/s on q beside 1 m on h is otherwise too ill-conditioned to solve.
    scale_x = np.array(_DIRECTIONS_X)
    for i, _, w in limits:
        scale_x[i] = min(scale_x[i], w)
    scale = np.concatenate([np.tile(scale_x, n + 1), np.tile(_DIRECTIONS_U, K), [1.0]])
    A = sp.csc_matrix((vals, (rows, cols)), shape=(len(b), size))
    wall = time.perf_counter()
    z, status, iterations, dual = minimize_last(A, np.array(b), n_eq, scale, _SETTINGS)
    converged = status in ("Solved", "AlmostSolved")
    d = z[:nx].reshape(n + 1, 5)
    v = z[nx:i_s].reshape(K, 2)
    return LPResult(
        float(z[i_s]) if converged else None,
        float(dual) if converged and dual is not None else None,
        status,
        converged,
        d + steps.x_base,
        np.repeat(v + steps.u_base, per, axis=0),
        iterations,
        time.perf_counter() - wall,
    )
