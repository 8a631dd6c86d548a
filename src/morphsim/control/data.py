"""What a control law is built on: the controller design and the model scheduled at one shape.

:class:`ControllerData` holds the TP-scheduled LPV model of eqs. (18)-(21), the vertex gains, the
sliding-mode data and the trim tables on the (lambda, xi) grid, checked once when it is built.
Scheduling: ``p = (lambda, xi)``; the TP weights are ``w(p) = w_lambda(lambda) (x) w_xi(xi)``
(C order, xi fastest), piecewise linear between the grid nodes as in
:meth:`morphsim.design.model.DesignArtefact.weights`, and ``A(p), B(p), K(p) = sum_i w_i (.)_i``.
The trim (alpha, elevator, throttle) is bilinear in the grid tables. :class:`Scheduled` is the
result at one shape, as a law sees it.

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphsim.aircraft.parameters import H0_M, V0_MPS, AircraftParameters, load_parameters
from morphsim.errors import InputError
from morphsim.util import DEG, bilinear, grid_position, interpolate_table

__all__ = ["ControllerData", "Scheduled"]

#: Keys of operating-point tables a design artefact may carry (degrees / %), checked in order.
_ARTEFACT_TRIM_KEYS = (
    ("sample_alpha_deg", "sample_elevator_deg", "sample_throttle_pct"),
    ("alpha_deg", "elevator_deg", "throttle_pct"),
)
#: Fields of :class:`ControllerData` a design artefact stores under their own names.
_ARTEFACT_MODEL_KEYS = ("weights_lambda", "weights_xi", "vertex_A", "vertex_B", "C")
#: Fields of :class:`ControllerData` a controller artefact (``controller_design.npz``) stores.
_CONTROLLER_KEYS = (
    "sweep_grid",
    "span_grid",
    *_ARTEFACT_MODEL_KEYS,
    "B2",
    "F",
    "smc_surface",
    "trim_alpha_rad",
    "trim_elevator_rad",
    "trim_throttle_pct",
    "gain_table",
)


def _array(name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    a = np.array(value, dtype=float)
    ok = a.ndim == len(shape) and all(
        s is None or s == n for s, n in zip(shape, a.shape, strict=False)
    )
    if not ok:
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name} has shape {a.shape}; expected {want}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite")
    a.setflags(write=False)
    return a


def _limits(name: str, value) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise InputError(f"{name} = {value!r} must be finite with lower < upper")
    return lo, hi


@dataclass(frozen=True, eq=False)
class ControllerData:
    """Everything a control law needs: TP model, vertex gains, sliding-mode data, trim tables.

    Attributes
    ----------
    sweep_grid, span_grid
        TP and trim grid in lambda (n1,) and xi (n2,), strictly increasing.
    weights_lambda, weights_xi
        TP weighting functions on the grid, (n1, r1) and (n2, r2); SN and NN.
    vertex_A, vertex_B, vertex_K
        Vertex systems and gains, (N, 7, 7), (N, 7, 2), (N, 2, 7), N = r1 r2, C order (the xi
        index fastest).
    B2
        Disturbance input matrix (7, nw) of eq. (31); AISMC uses ``||E B2||``.
    C, F
        Output matrix (2, 7) (the two error integrals) and the sliding-surface weight (2, 2)
        (full rank; F = I_2, notes.md on eq. 70).
    smc_surface
        S (2, 7) of the conventional SMC, ``sigma = S x``.
    trim_alpha_rad, trim_elevator_rad, trim_throttle_pct
        Design operating points on the grid (n1, n2); elevator-saturated points in the band where
        no trim exists (:func:`morphsim.aircraft.trim.operating_point`).
    V0_mps, h0_m
        Reference airspeed and altitude.
    elevator_limits_rad, throttle_limits_pct
        Actuator limits (lower, upper).
    """

    sweep_grid: np.ndarray
    span_grid: np.ndarray
    weights_lambda: np.ndarray
    weights_xi: np.ndarray
    vertex_A: np.ndarray
    vertex_B: np.ndarray
    vertex_K: np.ndarray
    B2: np.ndarray
    C: np.ndarray
    F: np.ndarray
    smc_surface: np.ndarray
    trim_alpha_rad: np.ndarray
    trim_elevator_rad: np.ndarray
    trim_throttle_pct: np.ndarray
    V0_mps: float = V0_MPS
    h0_m: float = H0_M
    elevator_limits_rad: tuple[float, float] = (-25.0 * DEG, 25.0 * DEG)
    throttle_limits_pct: tuple[float, float] = (0.0, 100.0)
    #: Gains designed at the grid nodes, (n1, n2, 2, 7); when given, K(p) interpolates them
    #: bilinearly instead of weighting ``vertex_K`` (the frozen-point route of the synthesis).
    gain_table: np.ndarray | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        for name in ("sweep_grid", "span_grid"):
            g = _array(name, getattr(self, name), (None,))
            if g.size < 2 or not np.all(np.diff(g) > 0.0):
                raise InputError(f"{name} must hold at least 2 strictly increasing values")
            put(self, name, g)
        n1, n2 = self.sweep_grid.size, self.span_grid.size
        put(self, "weights_lambda", _array("weights_lambda", self.weights_lambda, (n1, None)))
        put(self, "weights_xi", _array("weights_xi", self.weights_xi, (n2, None)))
        r1, r2 = self.weights_lambda.shape[1], self.weights_xi.shape[1]
        n = r1 * r2
        for name, shape in (
            ("vertex_A", (n, 7, 7)),
            ("vertex_B", (n, 7, 2)),
            ("vertex_K", (n, 2, 7)),
            ("B2", (7, None)),
            ("C", (2, 7)),
            ("F", (2, 2)),
            ("smc_surface", (2, 7)),
            ("trim_alpha_rad", (n1, n2)),
            ("trim_elevator_rad", (n1, n2)),
            ("trim_throttle_pct", (n1, n2)),
        ):
            put(self, name, _array(name, getattr(self, name), shape))
        if np.linalg.matrix_rank(self.F) < 2:
            raise InputError(f"F = {self.F.tolist()} must be full rank")
        for name in ("V0_mps", "h0_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise InputError(f"{name} = {v!r} must be finite")
            put(self, name, v)
        put(self, "elevator_limits_rad", _limits("elevator_limits_rad", self.elevator_limits_rad))
        put(self, "throttle_limits_pct", _limits("throttle_limits_pct", self.throttle_limits_pct))
        # One (N, 77) stack, so that A, B and K come out of a single dot product.
        stack = np.concatenate(
            [
                self.vertex_A.reshape(n, -1),
                self.vertex_B.reshape(n, -1),
                self.vertex_K.reshape(n, -1),
            ],
            axis=1,
        )
        put(self, "_stack", stack)
        put(
            self,
            "_trim_stack",
            np.stack(
                [self.trim_alpha_rad, self.trim_elevator_rad, self.trim_throttle_pct], axis=-1
            ),
        )
        put(self, "_grids", (tuple(self.sweep_grid.tolist()), tuple(self.span_grid.tolist())))
        if self.gain_table is not None:
            put(self, "gain_table", _array("gain_table", self.gain_table, (n1, n2, 2, 7)))
        # The schedule table: A, B, K (77) and the trim (3) at every grid node. The TP weights
        # are w_lambda (x) w_xi, each linear in its cell, so their weighted sum of the vertices
        # is bilinear in the cell: A(p), B(p), K(p) and the trim are one bilinear interpolation
        # of this table (the same in exact arithmetic as weighting the vertices at p).
        nodes = np.einsum("ia,jb->ijab", self.weights_lambda, self.weights_xi).reshape(n1, n2, -1)
        table = nodes @ stack
        if self.gain_table is not None:
            table[..., 63:] = self.gain_table.reshape(n1, n2, 14)
        put(self, "_schedule_table", np.concatenate([table, self._trim_stack], axis=-1))
        put(self, "_lower", np.array([self.elevator_limits_rad[0], self.throttle_limits_pct[0]]))
        put(self, "_upper", np.array([self.elevator_limits_rad[1], self.throttle_limits_pct[1]]))

    @property
    def fingerprint(self) -> str:
        """A digest of everything a law schedules from (the schedule table, B2, C, F, S and
        the limits): equal for equal designs, computed once."""
        known = self.__dict__.get("_fingerprint")
        if known is None:
            import hashlib

            digest = hashlib.sha1()
            for a in (self._schedule_table, self.B2, self.C, self.F, self.smc_surface):
                digest.update(np.ascontiguousarray(a).tobytes())
            digest.update(repr((self.elevator_limits_rad, self.throttle_limits_pct,
                                self.V0_mps, self.h0_m)).encode())  # fmt: skip
            known = digest.hexdigest()
            object.__setattr__(self, "_fingerprint", known)
        return known

    # Construction ------------------------------------------------------------------------------
    @classmethod
    def from_design(
        cls,
        artefact,
        vertex_K,
        B2,
        smc_surface,
        F=None,
        params: AircraftParameters | None = None,
        V0_mps: float = V0_MPS,
        h0_m: float = H0_M,
    ) -> ControllerData:
        """Controller data from a design artefact and the synthesis results.

        Parameters
        ----------
        artefact
            :class:`morphsim.design.model.DesignArtefact` (grids, TP weights and vertices, C).
        vertex_K, B2, smc_surface, F
            Vertex gains (N, 2, 7), disturbance matrix (7, nw), SMC surface (2, 7) and the
            sliding-surface weight (2, 2), default I_2.
        params
            Aircraft parameters for the actuator limits and, if the artefact has no
            operating-point tables, for computing them; default the calibrated set.
        V0_mps, h0_m
            Flight condition of the tables.

        Notes
        -----
        The artefact (format 1) stores ``sample_A``, ``sample_B`` and ``sample_trimmed`` but not
        the operating points' alpha, elevator and throttle. If it holds tables under the keys
        ``sample_alpha_deg, sample_elevator_deg, sample_throttle_pct`` (or the same without
        ``sample_``) they are used; otherwise they are computed here with
        :func:`morphsim.aircraft.trim.operating_point` on the grid (about 1 ms a point), the
        points the LPV samples were linearized about.
        """
        # Here, not at the top: a controller FMU, which loads a finished design, never trims.
        from morphsim.aircraft.trim import operating_point

        params = params or load_parameters()
        a = artefact.arrays
        lam, xi = np.asarray(a["sweep_grid"], float), np.asarray(a["span_grid"], float)
        tables = next(
            (
                [np.asarray(a[k], float) for k in keys]
                for keys in _ARTEFACT_TRIM_KEYS
                if all(k in a for k in keys)
            ),
            None,
        )
        if tables is not None:
            alpha, elevator = np.radians(tables[0]), np.radians(tables[1])
            throttle = tables[2]
        else:
            alpha, elevator, throttle = (np.empty((lam.size, xi.size)) for _ in range(3))
            for i, l_ in enumerate(lam):
                for j, x_ in enumerate(xi):
                    point = operating_point(params, float(l_), float(x_), V0_mps, h0_m)
                    alpha[i, j] = point.alpha_rad
                    elevator[i, j] = point.elevator_rad
                    throttle[i, j] = point.throttle_pct
        return cls(
            sweep_grid=lam,
            span_grid=xi,
            **{k: a[k] for k in _ARTEFACT_MODEL_KEYS},
            vertex_K=vertex_K,
            B2=B2,
            F=np.eye(2) if F is None else F,
            smc_surface=smc_surface,
            trim_alpha_rad=alpha,
            trim_elevator_rad=elevator,
            trim_throttle_pct=throttle,
            V0_mps=V0_mps,
            h0_m=h0_m,
            elevator_limits_rad=(params.elevator_min_deg * DEG, params.elevator_max_deg * DEG),
            throttle_limits_pct=(params.throttle_min_pct, params.throttle_max_pct),
        )

    # Evaluation --------------------------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return self.vertex_A.shape[0]

    @property
    def lower_limits(self) -> np.ndarray:
        """[elevator (rad), throttle (%)] lower limits."""
        return self._lower.copy()

    @property
    def upper_limits(self) -> np.ndarray:
        return self._upper.copy()

    def _cell(self, sweep_ratio: float, span_ratio: float) -> tuple[tuple[int, float], ...]:
        """Grid cell and fractions of (lambda, xi): ``((i, s), (j, t))``, clamped to the grid."""
        sweeps, spans = self._grids
        return grid_position(sweeps, float(sweep_ratio)), grid_position(spans, float(span_ratio))

    def weights(self, sweep_ratio: float, span_ratio: float) -> np.ndarray:
        """Flat vertex weights (N,) at (lambda, xi); equals ``DesignArtefact.weights``."""
        (i, s), (j, t) = self._cell(sweep_ratio, span_ratio)
        wl, wx = self.weights_lambda, self.weights_xi
        w_l = (1.0 - s) * wl[i] + s * wl[i + 1]
        w_x = (1.0 - t) * wx[j] + t * wx[j + 1]
        return np.outer(w_l, w_x).ravel()

    def scheduled(self, sweep_ratio, span_ratio):
        """``A(p), B(p), K(p)``: (7, 7), (7, 2), (2, 7), the weighted sums of the vertices;
        at arrays of lanes (lambda, xi), (lanes, 7, 7) and so on.

        With a ``gain_table``, K(p) is its bilinear interpolation instead.
        """
        A, B, K, _ = self._interpolated(sweep_ratio, span_ratio)
        return A, B, K

    def _interpolated(self, sweep_ratio, span_ratio):
        """A, B, K and the trim (alpha, elevator, throttle) at a point or at lanes: one bilinear
        interpolation of the schedule table (see ``__post_init__``)."""
        if type(sweep_ratio) is float and type(span_ratio) is float:
            (i, s), (j, t) = self._cell(sweep_ratio, span_ratio)
            m = bilinear(self._schedule_table, i, s, j, t)
        elif np.ndim(sweep_ratio) == 0 and np.ndim(span_ratio) == 0:
            return self._interpolated(float(sweep_ratio), float(span_ratio))
        else:
            lam, xi = np.broadcast_arrays(np.asarray(sweep_ratio, float),
                                          np.asarray(span_ratio, float))  # fmt: skip
            m = interpolate_table(self.sweep_grid, self.span_grid, self._schedule_table, lam, xi)
        lead = m.shape[:-1]
        A, B = m[..., :49].reshape(*lead, 7, 7), m[..., 49:63].reshape(*lead, 7, 2)
        return A, B, m[..., 63:77].reshape(*lead, 2, 7), m[..., 77:]

    def schedule(self, sweep_ratio, span_ratio) -> Scheduled:
        """The :class:`Scheduled` model and trim at (lambda, xi), or at arrays of lanes."""
        A, B, K, trim = self._interpolated(sweep_ratio, span_ratio)
        alpha = trim[..., 0] if trim.ndim > 1 else float(trim[0])  # a float at one point
        return Scheduled(sweep_ratio, span_ratio, A, B, K, alpha, trim[..., 1:], {})

    @classmethod
    def from_controller_artefact(cls, path) -> ControllerData:
        """Read ``controller_design.npz`` (a file, or the folder holding it)."""
        path = Path(path)
        npz = path / "controller_design.npz" if path.is_dir() else path
        with np.load(npz) as data:
            a = {k: data[k] for k in data.files}
        # The artefact stores no vertex gains: K(p) interpolates the gain table.
        n = a["vertex_A"].shape[0]
        return cls(**{k: a[k] for k in _CONTROLLER_KEYS}, vertex_K=np.zeros((n, 2, 7)))

    def trim(self, sweep_ratio: float, span_ratio: float) -> tuple[float, float, float]:
        """Scheduled trim ``(alpha_rad, elevator_rad, throttle_pct)``, bilinear in the tables."""
        (i, s), (j, t) = self._cell(sweep_ratio, span_ratio)
        v = bilinear(self._trim_stack, i, s, j, t)
        return float(v[0]), float(v[1]), float(v[2])

    def trims(self, sweep_ratio, span_ratio) -> np.ndarray:
        """:meth:`trim` at arrays of (lambda, xi), as an (n, 3) array: the same arithmetic on
        every point at once, so each row equals :meth:`trim` there to the last bit."""
        return interpolate_table(
            self.sweep_grid, self.span_grid, self._trim_stack, sweep_ratio, span_ratio
        )


@dataclass(eq=False)  # not frozen: one is made per shape of a morph, and frozen costs 2x
class Scheduled:
    """The scheduled model and trim at one shape (or at lanes' shapes, lanes first), plus the
    law's own matrices (``extra``) and the matrices as the law kernels take them (``rows``:
    rows of floats, or of lane arrays)."""

    sweep_ratio: float
    span_ratio: float
    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    alpha_trim: float
    u_trim: np.ndarray
    extra: dict
    rows: dict = field(default_factory=dict)
