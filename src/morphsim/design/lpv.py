"""LPV data: the Jacobian linearization A(lambda, xi), B(lambda, xi) sampled over the envelope.

Each sample linearizes the nonlinear model about the design operating point
(:func:`morphsim.aircraft.trim.operating_point`): the level-flight trim where it exists within the
actuator limits, and the elevator-saturated lift and thrust balance in the band where it does not.
Samples on a grid are cached on disk under a key made of the parameter set, the grid and the
source of the aircraft model, so a changed parameter file or model invalidates them.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphsim import numerics
from morphsim.aircraft import (
    aerodynamics,
    atmosphere,
    differentiation,
    dynamics,
    linearize,
    parameters,
    trim,
)
from morphsim.aircraft.linearize import augment, nonlinear_jacobians
from morphsim.aircraft.parameters import SPAN_RATIO_RANGE, SWEEP_RATIO_RANGE, AircraftParameters
from morphsim.aircraft.trim import operating_point
from morphsim.errors import InputError
from morphsim.records import value_equality
from morphsim.util import atomic_write

__all__ = [
    "LPVSamples",
    "check_grid",
    "default_cache_dir",
    "model_key",
    "sample_lpv",
    "sample_point",
    "sample_points",
]

#: Modules whose source defines the sampled model; editing any of them invalidates the cache.
_MODEL_MODULES = (aerodynamics, atmosphere, differentiation, dynamics, linearize, numerics,
                  parameters, trim)  # fmt: skip
_CACHE_FORMAT = 1


@value_equality
@dataclass(frozen=True)
class LPVSamples:
    """A, B (7x7, 7x2) and the operating points on a (lambda, xi) grid, indexed [i, j]."""

    sweep_ratio: np.ndarray
    span_ratio: np.ndarray
    A: np.ndarray  # (n_lambda, n_xi, 7, 7)
    B: np.ndarray  # (n_lambda, n_xi, 7, 2)
    trimmed: np.ndarray  # (n_lambda, n_xi) bool: equilibrium within the actuator limits
    pitch_residual: np.ndarray  # |qdot| at the operating point, rad/s^2 (0 where trimmed)
    alpha_deg: np.ndarray
    elevator_deg: np.ndarray
    throttle_pct: np.ndarray
    key: str

    @property
    def system(self) -> np.ndarray:
        """S = [A B], shape (n_lambda, n_xi, 7, 9)."""
        return np.concatenate([self.A, self.B], axis=-1)

    @property
    def grid(self) -> tuple[int, int]:
        return len(self.sweep_ratio), len(self.span_ratio)


def check_grid(n_sweep: int, n_span: int) -> None:
    for name, n in (("lambda", n_sweep), ("xi", n_span)):
        if not isinstance(n, (int, np.integer)) or n < 2:
            raise InputError(f"LPV grid needs at least 2 points per axis; got {n!r} in {name}")


def sample_point(params: AircraftParameters, sweep_ratio: float, span_ratio: float):
    """``(S, point)``: S = [A B] (7x9) at one shape and its operating point."""
    point = operating_point(params, sweep_ratio, span_ratio)
    A, B = augment(*nonlinear_jacobians(point, params))
    S = np.hstack([A, B])
    if not np.all(np.isfinite(S)):
        raise InputError(
            f"non-finite Jacobian sample at (lambda, xi) = ({sweep_ratio:g}, {span_ratio:g})"
        )
    return S, point


def sample_points(
    params: AircraftParameters, points, cache_dir: str | Path | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """S = [A B] at arbitrary shapes ``points`` (n, 2): (n, 7, 9), and the trimmed flags (n,).

    Cached like :func:`sample_lpv` (keyed by the parameters, the points and the model source):
    the design's validation samples, 2,000 random shapes and the offset grid, cost as much as
    the grid itself.
    """
    points = np.asarray(points, dtype=float)
    key = model_key(params, *points.shape, extra=points.tobytes())
    path = Path(cache_dir or default_cache_dir()) / f"points-{key}.npz"
    if path.exists():
        try:
            with np.load(path) as data:
                return data["S"], data["trimmed"]
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache file is recomputed and overwritten
    pairs = [sample_point(params, lam, xi) for lam, xi in points]
    S, trimmed = np.array([S for S, _ in pairs]), np.array([p.converged for _, p in pairs])
    atomic_write(path, lambda f: np.savez(f, S=S, trimmed=trimmed))
    return S, trimmed


def model_key(params: AircraftParameters, n_sweep: int, n_span: int, extra: bytes = b"") -> str:
    """Hash of the parameter set, the grid (or the points, ``extra``) and the model source."""
    h = hashlib.sha256()
    data = {k: v for k, v in params.to_dict().items() if k != "provenance"}
    h.update(json.dumps(data, sort_keys=True).encode())
    h.update(f"{n_sweep}x{n_span}/format{_CACHE_FORMAT}".encode())
    h.update(extra)
    for module in _MODEL_MODULES:
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()[:20]


def default_cache_dir() -> Path:
    """``$MORPHSIM_CACHE_DIR``, else ``~/.cache/morphsim``."""
    root = os.environ.get("MORPHSIM_CACHE_DIR")
    return Path(root) if root else Path.home() / ".cache" / "morphsim"


def sample_lpv(
    params: AircraftParameters,
    n_sweep: int = 41,
    n_span: int = 33,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
) -> LPVSamples:
    """Sample A, B on an ``n_sweep`` x ``n_span`` grid over the whole envelope (cached)."""
    check_grid(n_sweep, n_span)
    key = model_key(params, n_sweep, n_span)
    path = Path(cache_dir or default_cache_dir()) / f"lpv-{key}.npz"
    if use_cache and path.exists():
        try:
            with np.load(path) as data:
                return LPVSamples(**{k: data[k] for k in data.files if k != "key"}, key=key)
        except (OSError, ValueError, KeyError, TypeError):
            pass  # a damaged cache file is recomputed and overwritten
    lam = np.linspace(*SWEEP_RATIO_RANGE, n_sweep)
    xi = np.linspace(*SPAN_RATIO_RANGE, n_span)
    S = np.empty((n_sweep, n_span, 7, 9))
    fields = {
        k: np.empty((n_sweep, n_span))
        for k in ("pitch_residual", "alpha_deg", "elevator_deg", "throttle_pct")
    }
    trimmed = np.empty((n_sweep, n_span), bool)
    for i, l_ in enumerate(lam):
        for j, x_ in enumerate(xi):
            S[i, j], point = sample_point(params, l_, x_)
            trimmed[i, j] = point.converged
            fields["pitch_residual"][i, j] = 0.0 if point.converged else point.residual
            fields["alpha_deg"][i, j] = math.degrees(point.alpha_rad)
            fields["elevator_deg"][i, j] = math.degrees(point.elevator_rad)
            fields["throttle_pct"][i, j] = point.throttle_pct
    samples = LPVSamples(lam, xi, S[..., :7], S[..., 7:], trimmed, key=key, **fields)
    if use_cache:
        _write_cache(path, samples)
    return samples


def _write_cache(path: Path, samples: LPVSamples) -> None:
    fields = {k: getattr(samples, k) for k in samples.__dataclass_fields__}
    atomic_write(path, lambda f: np.savez(f, **fields))
