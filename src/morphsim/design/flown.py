"""Verification of the loop the laws fly: interpolated gains between the nodes, along the paths.

A frozen-point design is checked at its nodes by :mod:`morphsim.design.frozen`. The laws fly
something else: the gain K(p) interpolated bilinearly between the nodes (``gain_table`` of the
controller artefact, with :func:`morphsim.util.interpolate_table`, the laws' arithmetic) on the
real plant at p, which between the nodes is neither of the node
plants, and under the perturbations of the paper's case 2 is not the nominal plant at all. This
module checks that loop, ``A(p) + B(p) K(p)``, frozen at

* every point of a grid ``factor`` times denser per axis than the design grid, on the nominal
  plant linearized exactly there, and
* every controller sample of a morphing path, for the nominal plant and for each perturbed
  plant (eq. 72), linearized about its own operating point.

Frozen analysis is necessary, not sufficient, for the time-varying loop; the closed-loop runs
are the other half of the evidence.

Where the loop cannot be stable
-------------------------------
``det(A + B K) = phi(p) det(K_I)`` with ``phi(p) = det [A[:, :5], B]``, zero on the singular trim
curve. A Hurwitz 7 x 7 matrix has a negative determinant, so exactly on the curve no gain
stabilizes the loop (an integral mode at s = 0 is uncontrollable), and a continuous schedule must
change the sign of ``det K_I`` where the nominal ``phi`` does. A perturbed plant's ``phi``
vanishes a little away from the nominal curve (up to 1e-3 of the path here), and between the
two zeros no gain scheduled on p alone can give ``det(A + B K)`` the sign the perturbed plant
needs. Points where the plant's ``phi`` and the nominal plant's ``phi`` differ in sign are
counted apart (``forced``): unstable there is where the curve lies, not what the gains do.
Everywhere else an unstable point is a defect of the schedule (``unstable_avoidable``).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import astuple, dataclass, field
from pathlib import Path

import numpy as np

from morphsim.aircraft.dynamics import NOMINAL, Perturbation
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.records import value_equality
from morphsim.util import atomic_write, bilinear_weights, interpolate_table

__all__ = [
    "LoopCheck",
    "check_loops",
    "default_workers",
    "dense_points",
    "flown_loops",
    "path_plants",
    "path_shapes",
    "phi",
    "plant_samples",
    "spawned_map",
]


# Plants -----------------------------------------------------------------------------------------
def _sample_chunk(args) -> tuple[np.ndarray, np.ndarray]:
    params, points, perturbation = args
    from morphsim.aircraft.linearize import augment, nonlinear_jacobians
    from morphsim.aircraft.trim import TrimError, operating_point

    A = np.empty((len(points), 7, 7))
    B = np.empty((len(points), 7, 2))
    for k, (lam, xi) in enumerate(points):
        try:
            point = operating_point(params, float(lam), float(xi), perturbation=perturbation)
        except TrimError:
            # A perturbed plant with no balance at all, not even with the elevator at a limit:
            # linearized about the nominal operating point, which the laws schedule on.
            point = operating_point(params, float(lam), float(xi))
        A[k], B[k] = augment(*nonlinear_jacobians(point, params, perturbation))
    return A, B


def _cache_path(params, points, perturbations, cache_dir) -> Path:
    from morphsim.design.lpv import default_cache_dir, model_key

    h = hashlib.sha256(model_key(params, 0, 0).encode())
    h.update(np.ascontiguousarray(points).tobytes())
    h.update(repr([astuple(p) for p in perturbations]).encode())
    return Path(cache_dir or default_cache_dir()) / f"plants-{h.hexdigest()[:20]}.npz"


def plant_samples(
    params: AircraftParameters,
    points: np.ndarray,
    perturbations: Sequence[Perturbation] = (NOMINAL,),
    workers: int = 1,
    cache_dir: str | Path | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact Jacobians ``A (P, n, 7, 7)``, ``B (P, n, 7, 2)`` of each perturbed plant at ``points``
    (n, 2), about its own operating point (:func:`~morphsim.aircraft.trim.operating_point`;
    where a perturbed plant has none, about the nominal one), shared out over ``workers``
    spawned processes.

    Cached on disk as the LPV samples are (:func:`morphsim.design.lpv.sample_lpv`), under a key
    of the parameter set, the model source, the points and the perturbations.
    """
    points = np.asarray(points, float)
    path = _cache_path(params, points, perturbations, cache_dir)
    try:
        with np.load(path) as data:
            return data["A"], data["B"]
    except (OSError, ValueError, KeyError):
        pass  # missing or damaged: computed and written again
    A, B = _plant_samples(params, points, perturbations, workers)
    atomic_write(path, lambda f: np.savez(f, A=A, B=B))
    return A, B


def spawned_map(function: Callable, jobs: Sequence, workers: int) -> list:
    """``[function(job) for job in jobs]``, over ``workers`` spawned processes when more than
    one (spawned: no state of this process leaks into them)."""
    import multiprocessing

    if workers <= 1:
        return [function(job) for job in jobs]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        return list(pool.map(function, jobs))


def _plant_samples(params, points, perturbations, workers):
    chunks = np.array_split(np.arange(len(points)), max(1, 4 * workers))
    jobs = [(params, points[c], p) for p in perturbations for c in chunks if c.size]
    parts = spawned_map(_sample_chunk, jobs, workers)
    per = len(jobs) // len(perturbations)
    A = np.stack(
        [
            np.concatenate([a for a, _ in parts[k * per : (k + 1) * per]])
            for k in range(len(perturbations))
        ]
    )
    B = np.stack(
        [
            np.concatenate([b for _, b in parts[k * per : (k + 1) * per]])
            for k in range(len(perturbations))
        ]
    )
    return A, B


def phi(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``det [A[:, :5], B]`` over stacks: zero where (A, B) loses controllability at s = 0."""
    return np.linalg.det(np.concatenate([A[..., :5], B], axis=-1)[..., :7, :])


# Paths ------------------------------------------------------------------------------------------
def path_shapes(schedule, sample_period_s: float) -> np.ndarray:
    """(lambda, xi) at every controller sample from the morph's start to its end, (n, 2)."""
    n = math.ceil(schedule.duration_s / sample_period_s - 1e-9)
    times = schedule.start_s + np.arange(n + 1) * sample_period_s
    return np.array([[m.sweep_ratio, m.span_ratio] for m in map(schedule, times)])


def path_plants(params, schedule, shapes, perturbations, knots: int, workers: int = 1):
    """Each plant's A, B at the path's controller samples ``shapes`` (n, 2).

    The plants are linearized exactly at ``knots`` points evenly spaced along the straight path
    and interpolated linearly in the path coordinate between them (spacing 1/(knots - 1) of the
    path; with 1001 knots and the paper's morph that is at most three 2 ms samples apart). A and
    B are smooth in the shape, so the interpolation error is second order in the spacing; the
    gains, which change slope at every design-grid line, are evaluated at every sample.
    """
    (l0, x0), (l1, x1) = schedule.start, schedule.end
    length = np.array([l1 - l0, x1 - x0])
    axis = int(np.argmax(np.abs(length)))
    u = np.linspace(0.0, 1.0, knots)
    knot_points = np.array([l0, x0]) + u[:, None] * length
    A, B = plant_samples(params, knot_points, perturbations, workers)
    s = (shapes[:, axis] - (l0, x0)[axis]) / length[axis]
    k, t = bilinear_weights(u, s)
    t = t[:, None, None]
    return (1 - t) * A[:, k] + t * A[:, k + 1], (1 - t) * B[:, k] + t * B[:, k + 1]


# The check --------------------------------------------------------------------------------------
@value_equality
@dataclass(frozen=True)
class LoopCheck:
    """Frozen loops ``A + B K`` at a set of points, against the pole region and gamma_max."""

    name: str
    points: np.ndarray  # (n, 2) lambda, xi
    max_real: np.ndarray  # (n,) largest real part of the poles, 1/s
    damping: np.ndarray  # (n,) smallest damping ratio of the poles
    radius: np.ndarray  # (n,) largest pole modulus, rad/s
    hinf: np.ndarray  # (n,) H-inf norm w -> z (inf where unstable; nan where not computed)
    forced: np.ndarray  # (n,) bool: phi has the other sign than the nominal plant's there
    extra: dict = field(default_factory=dict)

    @property
    def unstable(self) -> np.ndarray:
        return ~(self.max_real < 0.0)

    def summary(self, zeta: float, gamma_max: float, limit: int = 8) -> dict:
        """Counts, worst values and the failing points (at most ``limit`` of each kind)."""
        unstable = self.unstable
        avoidable = unstable & ~self.forced
        stable = ~unstable
        low_damping = stable & (self.damping < zeta)
        above = stable & (self.hinf > gamma_max)

        def where(mask):
            k = np.flatnonzero(mask)[:limit]
            return [[round(float(a), 6), round(float(b), 6)] for a, b in self.points[k]]

        finite = stable & np.isfinite(self.hinf)
        return {
            "points": int(self.points.shape[0]),
            "unstable": int(unstable.sum()),
            "unstable_forced_by_the_curve": int((unstable & self.forced).sum()),
            "unstable_avoidable": int(avoidable.sum()),
            "unstable_avoidable_at": where(avoidable),
            "unstable_forced_at": where(unstable & self.forced),
            "max_real_eig": float(self.max_real.max()),
            "max_real_eig_outside_forced": float(
                self.max_real[~self.forced].max() if (~self.forced).any() else -math.inf
            ),
            "min_damping_stable": float(self.damping[stable].min()) if stable.any() else None,
            "below_damping": int(low_damping.sum()),
            "below_damping_at": where(low_damping),
            "max_radius": float(self.radius.max()),
            # None where no norm was computed (the paths): JSON has no NaN.
            "gamma_max_stable": float(self.hinf[finite].max()) if finite.any() else None,
            "above_gamma": int(above.sum()),
            "above_gamma_at": where(above),
            **self.extra,
        }


def check_loops(
    name: str,
    points: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    B2: np.ndarray | None = None,
    C: np.ndarray | None = None,
    norms: bool | np.ndarray = True,
    extra: dict | None = None,
    phi_followed: np.ndarray | None = None,
) -> LoopCheck:
    """Poles, damping, H-inf norms and the curve-forced flags of ``A + B K`` at each point
    (``phi_followed``: the phi whose sign each point's gain follows, the nominal trim's for
    the scheduled ``K(p)``; none forced when omitted)."""
    from morphsim.design.verify import hinf_norm, min_damping

    Acl = A + B @ K
    poles = np.linalg.eigvals(Acl)
    max_real = poles.real.max(axis=-1)
    hinf = np.full(len(points), math.nan)
    where = np.broadcast_to(np.asarray(norms, bool), hinf.shape)
    for k in np.flatnonzero(where & (max_real < 0.0)):
        hinf[k] = hinf_norm(Acl[k], B2, C)[0]
    hinf[where & ~(max_real < 0.0)] = math.inf
    forced = np.zeros(len(points), bool)
    if phi_followed is not None:
        forced = np.sign(phi(A, B)) != np.sign(phi_followed)
    return LoopCheck(
        name,
        np.asarray(points),
        max_real,
        min_damping(poles),
        np.abs(poles).max(axis=-1),
        hinf,
        forced,
        extra or {},
    )


def dense_points(sweep_grid, span_grid, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """The grid ``factor`` times denser per axis (the design grid's nodes included)."""
    fine = [np.linspace(g[0], g[-1], (len(g) - 1) * factor + 1) for g in (sweep_grid, span_grid)]
    return fine[0], fine[1]


def flown_loops(
    params: AircraftParameters,
    sweep_grid: np.ndarray,
    span_grid: np.ndarray,
    gain_table: np.ndarray,
    B2: np.ndarray,
    C: np.ndarray,
    schedule,
    sample_period_s: float,
    perturbations: dict[str, Perturbation],
    factor: int = 4,
    path_knots: int = 1001,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, LoopCheck]:
    """The dense-grid check and one path check per plant (name -> :class:`LoopCheck`).

    ``perturbations`` maps names to plants along the path (with ``"nominal"``). Stability and
    damping are checked everywhere, H-inf norms on the dense grid's every other line.
    """
    say = progress or (lambda _msg: None)
    lam, xi = dense_points(sweep_grid, span_grid, factor)
    grid = np.array([[a, b] for a in lam for b in xi])
    say(f"verification: plant on the {lam.size} x {xi.size} dense grid ({len(grid)} points)")
    A, B = plant_samples(params, grid, (NOMINAL,), workers)
    K = interpolate_table(sweep_grid, span_grid, gain_table, grid[:, 0], grid[:, 1])
    # Norms on every other dense line (the design nodes, the cells' and edges' midpoints):
    # a norm costs ~3 ms, an eigenvalue check far less.
    step = max(1, factor // 2)
    on = np.zeros((lam.size, xi.size), bool)
    on[::step, ::step] = True
    extra = {
        "grid": [int(lam.size), int(xi.size)],
        "norm_grid": [int(on[:, 0].sum()), int(on[0].sum())],
    }
    out = {
        "dense_grid": check_loops(
            "dense_grid", grid, A[0], B[0], K, B2, C, norms=on.reshape(-1), extra=extra
        )
    }
    shapes = path_shapes(schedule, sample_period_s)
    names = list(perturbations)
    say(
        f"verification: {len(names)} plants along the path ({len(shapes)} samples, "
        f"linearized at {path_knots} knots)"
    )
    A, B = path_plants(
        params, schedule, shapes, [perturbations[n] for n in names], path_knots, workers
    )
    K = interpolate_table(sweep_grid, span_grid, gain_table, shapes[:, 0], shapes[:, 1])
    nominal = phi(A[names.index("nominal")], B[names.index("nominal")])
    for k, name in enumerate(names):
        out[f"path:{name}"] = check_loops(
            f"path:{name}", shapes, A[k], B[k], K, B2, C, norms=False, phi_followed=nominal
        )
    return out


def default_workers() -> int:
    return min(os.cpu_count() or 1, 2)
