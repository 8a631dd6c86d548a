"""The LPV model of eqs. (18)-(20) flown as a plant: the design model, about the scheduled trim.

The paper designs its controllers on the LPV model (18) and says that its case 1 assumes that
model "established accurately". This module flies it: numpy only, so that an FMU can carry it.

The model
---------
At each shape p = (lambda, xi) the design linearized eq. (11) about the operating point
``x*(p) = [V0, alpha*(p), 0, theta*(p), h0]``, ``u*(p) = [elevator*(p), throttle*(p)]``:
``A(p) = df/dx``, ``B(p) = df/du`` there. The plant keeps the aircraft block of (19), the first
five rows and columns (``[V, alpha, q, theta, h]``; the two error integrals are the
controller's), and flies

    x' = A(p) (x - x*(p)) + B(p) (u - u*(p)),                                   (1)

in the absolute state x, with p = p(t) the shape the morphing inputs give.

Why it is written in the absolute state: the morph-induced forcing
-------------------------------------------------------------------
In the deviation ``z = x - x*(p(t))`` of (18), the chain rule gives

    z' = x' - (dx*/dp) p' = A(p) z + B(p) (u - u*(p)) - (dx*/dp) p',           (2)

so a morph drives the deviation model through the rate of the scheduled trim: the forcing
``-(dalpha*/dp) p'`` on the alpha row and ``-(dtheta*/dp) p'`` on the theta row (V*, q* and h*
do not move). (1) and (2) are the same model. Integrated in x, (1) needs no derivative of the
trim tables, whose bilinear interpolation has a gradient that jumps at every cell boundary;
:func:`trim_rate` gives that forcing for (2), and the tests check that both forms agree.

Where A and B come from (``source``)
------------------------------------
* ``"samples"`` (default): the Jacobians sampled at the design grid's nodes
  (``design_model.npz``: ``sample_A``, ``sample_B``), interpolated bilinearly in each cell;
* ``"tp"``: the TP model of eq. (22), ``sum_k w_k(p) (A_k, B_k)`` over the 12 vertices, the
  model the polytopic design used. Its weights are linear in each cell, so it too is bilinear
  in its values at the nodes, which is how it is tabulated here (the same numbers).

The trims are the controller design's tables (``controller_design.npz``), the operating points
the samples were taken about; in the band where eq. (17) has no trim within the elevator's
limits they are the elevator-saturated balances, about which the linearization is no longer an
equilibrium's (docs/design_model.md).

The shape and the inputs are held, and the shape extrapolated, as :mod:`morphsim.aircraft.stepper`
does for the nonlinear plant: RK4 sub-steps with the controls held and the shape from its
second-order Taylor expansion at each stage time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from morphsim.aircraft.dynamics import MorphingState, Perturbation
from morphsim.aircraft.parameters import H0_M, V0_MPS, check_shape
from morphsim.aircraft.stepper import Stepper, extrapolate, rk4
from morphsim.errors import InputError
from morphsim.util import bilinear, grid_position

__all__ = [
    "LPV_SOURCES",
    "ROW_A",
    "ROW_B",
    "ROW_FORCING",
    "ROW_TRIM",
    "LPVPlantData",
    "LPVPoint",
    "LPVStart",
    "LPVStepper",
    "perturbation_weights",
    "trim_rate",
]

LPV_SOURCES = ("samples", "tp")
#: The perturbation parts beside the design (``build_fmus.py`` writes them for the LPV FMU).
PARTS_FILE = "lpv_parts.npz"
_N = 5  # the aircraft's states
#: The layout of a row of :attr:`LPVPlantData.node_table`, one per node: A (25, row-major),
#: B (10), the trim (alpha, theta, elevator, throttle) and the forcing (5).
ROW_A, ROW_B, ROW_TRIM, ROW_FORCING = slice(0, 25), slice(25, 35), slice(35, 39), slice(39, 44)


def _table(name: str, value, shape: tuple) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.shape != shape:
        raise InputError(f"{name} has shape {a.shape}; expected {shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} holds non-finite values")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class LPVPlantData:
    """A(p), B(p) and the trim x*(p), u*(p) on the design grid.

    Attributes
    ----------
    sweep_grid, span_grid
        The grid in lambda (n1,) and xi (n2,), strictly increasing.
    A, B
        The aircraft block at the nodes, (n1, n2, 5, 5) and (n1, n2, 5, 2); per second, with the
        states in SI units (m/s, rad, rad/s, rad, m) and the controls in rad and %.
    trim_alpha_rad, trim_theta_rad, trim_elevator_rad, trim_throttle_pct
        The operating points at the nodes, (n1, n2).
    V0_mps, h0_m
        The trim's airspeed and altitude (the same at every shape).
    source
        Where A and B came from: ``"samples"`` or ``"tp"`` (module docstring).
    node_table
        Derived: A, B, the trims and the forcing, one row of 44 per node (:data:`ROW_A` ...),
        what :meth:`point` interpolates.
    """

    sweep_grid: np.ndarray
    span_grid: np.ndarray
    A: np.ndarray
    B: np.ndarray
    trim_alpha_rad: np.ndarray
    trim_theta_rad: np.ndarray
    trim_elevator_rad: np.ndarray
    trim_throttle_pct: np.ndarray
    V0_mps: float = V0_MPS
    h0_m: float = H0_M
    source: str = "samples"
    #: The parts of eq. (72) at the nodes (:func:`morphsim.aircraft.linearize.perturbation_parts`):
    #: (n1, n2, 4, 5, 5), (n1, n2, 4, 5, 2), (n1, n2, 4, 5); None: the plant cannot be perturbed.
    A_parts: np.ndarray | None = None
    B_parts: np.ndarray | None = None
    f_parts: np.ndarray | None = None
    #: The perturbed plant's acceleration at the nominal trim, (n1, n2, 5): d of
    #: :func:`perturbation_weights` (zero for the nominal plant).
    forcing: np.ndarray | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        for name in ("sweep_grid", "span_grid"):
            g = np.array(getattr(self, name), dtype=float)
            if g.ndim != 1 or g.size < 2 or not np.all(np.diff(g) > 0.0):
                raise InputError(f"{name} must hold at least 2 strictly increasing values")
            put(self, name, g)
        n1, n2 = self.sweep_grid.size, self.span_grid.size
        put(self, "A", _table("A", self.A, (n1, n2, _N, _N)))
        put(self, "B", _table("B", self.B, (n1, n2, _N, 2)))
        trims = ("trim_alpha_rad", "trim_theta_rad", "trim_elevator_rad", "trim_throttle_pct")
        for name in trims:
            put(self, name, _table(name, getattr(self, name), (n1, n2)))
        for name in ("V0_mps", "h0_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise InputError(f"{name} = {v!r} must be finite")
            put(self, name, v)
        if self.source not in LPV_SOURCES:
            raise InputError(f"source = {self.source!r} is not one of {LPV_SOURCES}")
        parts = {"A_parts": (4, _N, _N), "B_parts": (4, _N, 2), "f_parts": (4, _N)}
        given = [getattr(self, name) is not None for name in parts]
        if any(given) and not all(given):
            raise InputError("A_parts, B_parts and f_parts come together, or not at all")
        for name, shape in parts.items():
            if getattr(self, name) is not None:
                put(self, name, _table(name, getattr(self, name), (n1, n2, *shape)))
        forcing = np.zeros((n1, n2, _N)) if self.forcing is None else self.forcing
        put(self, "forcing", _table("forcing", forcing, (n1, n2, _N)))
        stack = [self.A.reshape(n1, n2, -1), self.B.reshape(n1, n2, -1)]
        stack += [getattr(self, name)[..., None] for name in trims]
        stack.append(self.forcing)
        put(self, "node_table", np.concatenate(stack, axis=-1))
        put(self, "_grids", (tuple(self.sweep_grid.tolist()), tuple(self.span_grid.tolist())))

    @classmethod
    def from_artefacts(
        cls,
        design_model: Mapping[str, np.ndarray],
        controller: Mapping[str, np.ndarray],
        source: str = "samples",
    ) -> LPVPlantData:
        """The plant of a design: ``design_model.npz``'s arrays (the samples and the TP model)
        and ``controller_design.npz``'s (the trims), which must share one grid."""
        if source not in LPV_SOURCES:
            raise InputError(f"source = {source!r} is not one of {LPV_SOURCES}")
        for name in ("sweep_grid", "span_grid"):
            a, b = np.asarray(design_model[name]), np.asarray(controller[name])
            if a.shape != b.shape or not np.array_equal(a, b):
                raise InputError(
                    f"the design model's {name} ({a.size} nodes) and the controller design's "
                    f"({b.size} nodes) differ: they must come from one design"
                )
        if source == "samples":
            A, B = design_model["sample_A"], design_model["sample_B"]
        else:
            nodes = np.einsum("ia,jb->ijab", design_model["weights_lambda"],
                              design_model["weights_xi"])  # fmt: skip
            n1, n2 = nodes.shape[:2]
            nodes = nodes.reshape(n1, n2, -1)
            A = np.einsum("ijk,kab->ijab", nodes, design_model["vertex_A"])
            B = np.einsum("ijk,kab->ijab", nodes, design_model["vertex_B"])
        return cls(
            design_model["sweep_grid"],
            design_model["span_grid"],
            np.asarray(A)[..., :_N, :_N],
            np.asarray(B)[..., :_N, :],
            controller["trim_alpha_rad"],
            controller["trim_theta_rad"],
            controller["trim_elevator_rad"],
            controller["trim_throttle_pct"],
            source=source,
        )

    @classmethod
    def from_design(cls, folder, source: str = "samples") -> LPVPlantData:
        """The plant of the design in ``folder`` (``design_model.npz`` and
        ``controller_design.npz``, as ``morphsim design`` writes them)."""
        arrays = []
        for name in ("design_model.npz", "controller_design.npz"):
            path = Path(folder) / name
            if not path.is_file():
                raise InputError(f"{path} not found: the LPV plant needs a design folder")
            with np.load(path) as npz:
                arrays.append({k: npz[k] for k in npz.files})
        data = cls.from_artefacts(*arrays, source=source)
        parts = Path(folder) / PARTS_FILE
        if not parts.is_file():
            return data
        with np.load(parts) as npz:
            for name in ("sweep_grid", "span_grid"):
                if not np.array_equal(npz[name], getattr(data, name)):
                    raise InputError(f"{parts}: its {name} is not the design's")
            return replace(data, **{k: npz[k] for k in ("A_parts", "B_parts", "f_parts")})

    def perturbed(self, perturbation: Perturbation) -> LPVPlantData:
        """The plant with the perturbations of eq. (72): ``A + Delta A``, ``B + Delta B`` and
        the forcing d at every node (:func:`perturbation_weights`), which the bilinear
        interpolation carries between the nodes (the weights are the same everywhere)."""
        if perturbation == Perturbation():
            return self
        if self.A_parts is None:
            raise InputError(
                f"perturbation {perturbation} needs the LPV model's perturbation parts "
                f"({PARTS_FILE}, written by build_fmus.py beside the design)"
            )
        w = perturbation_weights(perturbation)
        return replace(
            self,
            A=self.A + np.tensordot(self.A_parts, w, axes=([2], [0])),
            B=self.B + np.tensordot(self.B_parts, w, axes=([2], [0])),
            forcing=np.tensordot(self.f_parts, w, axes=([2], [0])),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """The plant as named arrays (``np.savez``); :meth:`from_arrays` reads them back."""
        names = ("sweep_grid", "span_grid", "A", "B", "trim_alpha_rad", "trim_theta_rad",
                 "trim_elevator_rad", "trim_throttle_pct")  # fmt: skip
        out = {name: getattr(self, name) for name in names}
        out["forcing"] = self.forcing
        for name in ("A_parts", "B_parts", "f_parts"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        out.update(V0_mps=np.array(self.V0_mps), h0_m=np.array(self.h0_m))
        out["source"] = np.array(self.source)
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> LPVPlantData:
        """The inverse of :meth:`arrays`."""
        kwargs = {k: arrays[k] for k in arrays if k not in ("V0_mps", "h0_m", "source")}
        return cls(**kwargs, V0_mps=float(arrays["V0_mps"]), h0_m=float(arrays["h0_m"]),
                   source=str(arrays["source"]))  # fmt: skip

    def _cell(self, sweep_ratio: float, span_ratio: float):
        sweeps, spans = self._grids
        return grid_position(sweeps, float(sweep_ratio)), grid_position(spans, float(span_ratio))

    def point(self, sweep_ratio: float, span_ratio: float) -> LPVPoint:
        """A, B, x* and u* at (lambda, xi): one bilinear interpolation of the node table."""
        (i, s), (j, t) = self._cell(sweep_ratio, span_ratio)
        return LPVPoint(bilinear(self.node_table, i, s, j, t).tolist(), self.V0_mps, self.h0_m)


class LPVPoint:
    """The LPV model at one shape: A (5, 5), B (5, 2), the forcing d (5,), the trim state and
    controls, all read from one interpolated row of the node table.

    A plain class with the row as floats: the plant makes three of these at every step, and
    the arrays are built only when read (:meth:`equilibrium`, the tests).
    """

    __slots__ = ("u_trim", "values", "x_trim")

    def __init__(self, values: list[float], V0_mps: float, h0_m: float) -> None:
        #: The row as floats: A (row-major), B, the trim (alpha, theta, elevator, throttle)
        #: and the forcing; what :meth:`derivative` reads.
        self.values = values
        alpha, theta, elevator, throttle = values[ROW_TRIM]
        self.x_trim = (V0_mps, alpha, 0.0, theta, h0_m)
        self.u_trim = (elevator, throttle)

    @property
    def A(self) -> np.ndarray:
        return np.array(self.values[ROW_A]).reshape(_N, _N)

    @property
    def B(self) -> np.ndarray:
        return np.array(self.values[ROW_B]).reshape(_N, 2)

    @property
    def forcing(self) -> np.ndarray:
        """d, the perturbed plant's acceleration at the trim (zero for the nominal plant)."""
        return np.array(self.values[ROW_FORCING])

    def derivative(self, x: Sequence[float], elevator_rad: float, throttle_pct: float) -> list:
        """Eq. (1) of the module: ``A (x - x*) + B (u - u*) + d``, as five floats.

        Float arithmetic on :attr:`values`, each row summed left to right (the A terms, then
        the B terms, then d): 4x faster than numpy on 5 x 5, and the order the batch engine's
        lanes sum in (:mod:`morphsim.sweep.batch`)."""
        v, (x0, _, _, _, x4) = self.values, self.x_trim
        d0, d1, d2, d3, d4 = x[0] - x0, x[1] - v[35], x[2], x[3] - v[36], x[4] - x4
        de, dT = elevator_rad - v[37], throttle_pct - v[38]
        return [
            v[k] * d0
            + v[k + 1] * d1
            + v[k + 2] * d2
            + v[k + 3] * d3
            + v[k + 4] * d4
            + v[25 + 2 * r] * de
            + v[26 + 2 * r] * dT
            + v[39 + r]
            for r, k in enumerate(range(0, 25, 5))
        ]

    def equilibrium(self) -> tuple[list[float], tuple[float, float]]:
        """The level-flight equilibrium of the model at this shape, at V0 and h0: the trim
        itself for the nominal plant; with a forcing, the alpha, theta, elevator and throttle
        that null the V, alpha, q and h rows (q = 0 nulls the theta row)."""
        forcing = self.forcing
        if not np.any(forcing):
            return list(self.x_trim), self.u_trim
        A = self.A
        columns = np.column_stack([A[:, 1], A[:, 3], self.B])  # alpha, theta, u
        rows = [0, 1, 2, 4]
        try:
            da, dth, de, dT = np.linalg.solve(columns[rows], -forcing[rows])
        except np.linalg.LinAlgError:
            raise InputError(
                "the perturbed LPV model has no level-flight equilibrium at this shape "
                "(singular in alpha, theta, elevator and throttle)"
            ) from None
        V, a, q, th, h = self.x_trim
        return [V, a + da, q, th + dth, h], (self.u_trim[0] + de, self.u_trim[1] + dT)


def trim_rate(data: LPVPlantData, morph: MorphingState) -> np.ndarray:
    """``(dx*/dp) p'`` at ``morph``: the rate of the scheduled trim, the forcing of the deviation
    form (2) (module docstring), from the gradient of the bilinear trim tables in the cell
    that holds the shape (one-sided at a cell boundary: the cell ``grid_position`` picks)."""
    (i, s), (j, t) = data._cell(morph.sweep_ratio, morph.span_ratio)
    dl = data.sweep_grid[i + 1] - data.sweep_grid[i]
    dx = data.span_grid[j + 1] - data.span_grid[j]
    rate = np.zeros(_N)
    for row, table in ((1, data.trim_alpha_rad), (3, data.trim_theta_rad)):
        c = table[i : i + 2, j : j + 2]
        d_lambda = ((1.0 - t) * (c[1, 0] - c[0, 0]) + t * (c[1, 1] - c[0, 1])) / dl
        d_xi = ((1.0 - s) * (c[0, 1] - c[0, 0]) + s * (c[1, 1] - c[1, 0])) / dx
        rate[row] = d_lambda * morph.sweep_rate + d_xi * morph.span_rate
    return rate


def perturbation_weights(perturbation: Perturbation) -> np.ndarray:
    """The weights (4,) of the drag, lift, moment and thrust parts in ``Delta A``, ``Delta B``
    and the forcing that eq. (72) adds to the LPV model about the nominal trim.

    Derivation. With the perturbations, eq. (11) is ``x' = E_m^-1 (F_m + W_m)`` where every
    mass and inertia is ``k = 1 + Delta m`` times the nominal one: ``E_m = k E``, and the weight,
    the inertial and the morphing loads of ``F + W`` are k times theirs, while the drag, lift and
    moment are ``c_i = (1 + Delta C_i)(1 + Delta Q)`` times theirs and the thrust is unchanged.
    So ``x' = E^-1 R + sum_i (c_i / k) E^-1 F_i + (1 / k) E^-1 F_T``, with R the mass-borne loads
    and ``F_i`` the drag, lift and moment columns of F: affine in ``c_i / k`` and ``1 / k``, at
    every state. Differentiated at the nominal trim, the perturbed model's A, B and its
    state derivative there (zero for the nominal model) are the nominal ones plus

        Delta A = sum_i w_i A_i,   Delta B = sum_i w_i B_i,   d = sum_i w_i f_i,

    with ``w = (c_D / k - 1, c_L / k - 1, c_M / k - 1, 1 / k - 1)`` and ``A_i``, ``B_i``,
    ``f_i`` the parts of :func:`morphsim.aircraft.linearize.perturbation_parts`. Every entry of
    A that the drag, lift or moment feeds (the aerodynamic derivatives, through E^-1 also in the
    q row) scales with its ``c_i / k``; the thrust entries with ``1 / k``; the gravity, inertial
    and kinematic entries (``-g``, ``1``, ``V0``) not at all. ``d`` is the perturbed plant's
    acceleration at the nominal trim: a perturbation moves the trim, which the plant then has to
    be flown to.
    """
    p = perturbation
    k, q = 1.0 + p.mass, 1.0 + p.Q
    return np.array([q * (1.0 + p.CD) / k - 1.0, q * (1.0 + p.CL) / k - 1.0,
                     q * (1.0 + p.CM) / k - 1.0, 1.0 / k - 1.0])  # fmt: skip


class LPVStart(NamedTuple):
    """Where an :class:`LPVStepper` starts: the state and the controls that hold it there."""

    x: tuple[float, ...]
    u: tuple[float, float]

    @property
    def elevator_rad(self) -> float:
        return self.u[0]

    @property
    def throttle_pct(self) -> float:
        return self.u[1]


class LPVStepper(Stepper):
    """The LPV plant advanced over communication steps: :class:`~morphsim.aircraft.stepper.
    AircraftStepper`'s interface, so that the aircraft FMU's adapter flies either plant.

    Parameters
    ----------
    data
        The plant.
    state
        ``[V (m/s), alpha (rad), q (rad/s), theta (rad), h (m)]``, absolute.
    max_substep_s, time_s
        As for :class:`~morphsim.aircraft.stepper.Stepper`.
    """

    def __init__(
        self, data: LPVPlantData, state, max_substep_s: float = 0.002, time_s: float = 0.0
    ) -> None:
        super().__init__(state, max_substep_s, time_s)
        self.data = data
        self._points: dict = {}  # shape -> LPVPoint, for the stage times of one step

    @classmethod
    def trimmed(
        cls, data: LPVPlantData, sweep_ratio: float, span_ratio: float, **kwargs
    ) -> tuple[LPVStepper, LPVStart]:
        """A stepper at the level-flight equilibrium of a shape (the scheduled trim, for the
        nominal plant), and where it starts."""
        check_shape(sweep_ratio, span_ratio)
        x, u = data.point(sweep_ratio, span_ratio).equilibrium()
        return cls(data, x, **kwargs), LPVStart(tuple(x), u)

    def _point(self, morph: MorphingState) -> LPVPoint:
        key = (morph.sweep_ratio, morph.span_ratio)
        point = self._points.get(key)
        if point is None:
            check_shape(*key)
            if len(self._points) > 8:  # the stage shapes of one step, and the last step's
                self._points.clear()
            point = self._points[key] = self.data.point(*key)
        return point

    @staticmethod
    def _rate(tau: float, x, stages: dict, elevator_rad, throttle_pct):
        return stages[tau].derivative(x, elevator_rad, throttle_pct)

    def advance(
        self, h: float, elevator_rad: float, throttle_pct: float, morph: MorphingState
    ) -> list[float]:
        """Advance over ``h`` seconds with held controls; ``morph`` is the shape at the start,
        extrapolated to each RK4 stage time. A failed step leaves the stepper where it was."""
        if h != self._step_s:  # a new step size (or NaN): checked and split once
            self._split(h)
        for name, value in (("elevator", elevator_rad), ("throttle", throttle_pct)):
            if not math.isfinite(value):
                raise InputError(f"{name} = {value!r} is not finite")
        dt, x = self._substep_s, self._values
        half = 0.5 * dt
        for k in range(self._substeps):
            m = morph if k == 0 else extrapolate(morph, k * dt)
            # The model at rk4's stage times (0, dt/2, dt), each shape extrapolated once.
            stages = {0.0: self._point(m), half: self._point(extrapolate(m, half)),
                      dt: self._point(extrapolate(m, dt))}  # fmt: skip
            x = rk4(self._rate, 0.0, x, dt, stages, elevator_rad, throttle_pct)
        return self._stepped(x)

    def _alpha_rate(self, elevator_rad: float, throttle_pct: float, morph: MorphingState):
        return self._point(morph).derivative(self._values, elevator_rad, throttle_pct)[1]
