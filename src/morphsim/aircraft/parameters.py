"""Physical parameters of the morphing aircraft and the shape laws built on them.

Published values (reference paper, Tables 1-2 and Section III.A) have defaults here. The values the
paper does not print (masses, inertias, wing area and chord laws) come from the versioned data file
``morphsim/data/aircraft_parameters.json``, which :mod:`morphsim.aircraft.calibration` writes.

Shape conventions (paper, Section III): sweep ratio ``lambda = Lambda / 45 deg`` in [0, 1] and span
ratio ``xi = Delta / l1`` in [0, 0.8], where ``Delta`` is the extension of each outer wing.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path

import numpy as np

from morphsim.errors import InputError
from morphsim.util import atomic_write

__all__ = [
    "H0_M",
    "PARAMETER_FILE",
    "SPAN_RATIO_RANGE",
    "SWEEP_RATIO_RANGE",
    "V0_MPS",
    "AircraftParameters",
    "check_shape",
    "load_parameters",
    "save_parameters",
]

SWEEP_RATIO_RANGE = (0.0, 1.0)
SPAN_RATIO_RANGE = (0.0, 0.8)
#: The paper's operating point (Section III): h0 = 9144 m, V0 = 170.15 m/s.
V0_MPS = 170.15
H0_M = 9144.0
PARAMETER_FILE = "aircraft_parameters.json"


def check_shape(sweep_ratio: float, span_ratio: float) -> None:
    """Raise ``ValueError`` naming the bad value unless (lambda, xi) is inside the envelope."""
    if (
        type(sweep_ratio) is float
        and type(span_ratio) is float
        and SWEEP_RATIO_RANGE[0] <= sweep_ratio <= SWEEP_RATIO_RANGE[1]
        and SPAN_RATIO_RANGE[0] <= span_ratio <= SPAN_RATIO_RANGE[1]
    ):
        return  # the common case, every step: two comparisons each
    for name, value, (low, high) in (
        ("sweep ratio lambda", sweep_ratio, SWEEP_RATIO_RANGE),
        ("span ratio xi", span_ratio, SPAN_RATIO_RANGE),
    ):
        v = float(np.real(value))
        if not math.isfinite(v) or not (low <= v <= high):
            raise InputError(f"{name} = {v!r} is outside the envelope [{low:g}, {high:g}]")


@dataclass(frozen=True)
class AircraftParameters:
    """Mass, geometry and propulsion data; SI units unless a name says otherwise.

    Masses and inertias of the wings are per wing (one side); the aircraft has two of each, so
    ``m_t = m_b + 2 m_1 + 2 m_2``. ``J_2`` and ``J_3`` are the differences between a wing panel's
    inertia about its chordwise and its spanwise axis: swept by ``Lambda``, a panel adds
    ``J sin^2(Lambda)`` to the pitch inertia (eq. 15).
    """

    # Published.
    mass_total_kg: float = 907.0  # m_t, Table 1
    thrust_per_throttle_N: float = 129.27  # T_dT, N per % throttle
    body_cg_offset_m: float = 0.3  # b, Table 2: body CG ahead of the wing pivot
    inner_wing_length_m: float = 2.5  # l_1, Table 2
    outer_wing_length_m: float = 2.0  # l_2, Table 2
    max_sweep_deg: float = 45.0  # Lambda at lambda = 1
    gravity_mps2: float = 9.8  # the paper's g: (A.1) prints A14 = -9.8000
    # Reconstructed (calibrated).
    inner_wing_mass_kg: float = 30.0  # m_1, per wing
    outer_wing_mass_kg: float = 20.0  # m_2, per wing
    body_inertia_kgm2: float = 2000.0  # J_y, body about its own CG
    inner_wing_inertia_kgm2: float = 10.0  # J_2, per wing
    outer_wing_inertia_kgm2: float = 5.0  # J_3, per wing
    inner_chord_m: float = 2.1  # chord of the inner panel
    outer_chord_m: float = 1.65  # chord of the exposed outer panel
    area_sweep_exponent: float = 0.5  # S ~ cos(Lambda)^p
    reference_chord_m: float = 1.5  # cbar at (lambda, xi) = (0, 0)
    extended_reference_chord_m: float = 1.5  # cbar at (lambda, xi) = (0, 0.8); linear in xi
    chord_sweep_exponent: float = 0.0  # cbar ~ cos(Lambda)^-p
    # Actuator limits.
    elevator_min_deg: float = -25.0
    elevator_max_deg: float = 25.0
    throttle_min_pct: float = 0.0
    throttle_max_pct: float = 100.0
    provenance: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "provenance":
                continue
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"parameter {f.name} = {value!r} must be a finite number")
        if self.body_mass_kg <= 0.0:
            raise InputError(
                f"wing masses 2*({self.inner_wing_mass_kg} + {self.outer_wing_mass_kg}) kg leave "
                f"no body mass out of m_t = {self.mass_total_kg} kg"
            )
        for name in (
            "inner_wing_mass_kg",
            "outer_wing_mass_kg",
            "body_inertia_kgm2",
            "inner_wing_inertia_kgm2",
            "outer_wing_inertia_kgm2",
        ):
            if getattr(self, name) < 0.0:
                raise InputError(f"parameter {name} = {getattr(self, name)!r} must be >= 0")

    @property
    def body_mass_kg(self) -> float:
        """m_b = m_t - 2 m_1 - 2 m_2."""
        return self.mass_total_kg - 2.0 * (self.inner_wing_mass_kg + self.outer_wing_mass_kg)

    # Shape laws -------------------------------------------------------------------------------
    def sweep_angle_rad(self, sweep_ratio):
        """Lambda = lambda * 45 deg, in radians."""
        return sweep_ratio * math.radians(self.max_sweep_deg)

    def extension_m(self, span_ratio):
        """Delta = xi * l_1, the extension of each outer wing."""
        return span_ratio * self.inner_wing_length_m

    def outer_wing_centroid_m(self, span_ratio):
        """l_Delta: distance of the outer-wing centroid from the pivot, along the wing.

        The outer panel (length l_2) slides out of the inner one: retracted, it spans
        [l_1 - l_2, l_1]; extended by Delta its centroid is at l_1 - l_2/2 + Delta.
        """
        return (
            self.inner_wing_length_m - 0.5 * self.outer_wing_length_m + self.extension_m(span_ratio)
        )

    def wing_area_m2(self, sweep_ratio, span_ratio, ns=None):
        """Reference area S_w: two panels' planform area, times cos(Lambda)^p for sweep.

        ``ns``: the math namespace (:mod:`morphsim.numerics`) of the kernels; numpy by default.
        """
        cos = np.cos if ns is None else ns.cos
        planform = 2.0 * (
            self.inner_chord_m * self.inner_wing_length_m
            + self.outer_chord_m * self.extension_m(span_ratio)
        )
        return planform * cos(self.sweep_angle_rad(sweep_ratio)) ** self.area_sweep_exponent

    def mean_chord_m(self, sweep_ratio, span_ratio, ns=None):
        """Reference chord of the moment coefficient, linear in xi, times cos(Lambda)^-p.

        An empirical law, not the geometric mean chord of the panels: (A.1)-(A.2) and Table 3
        together need cbar to grow with extension, while the outer panel's chord that the area
        law needs is smaller than the inner one's (docs/aircraft_model.md, "Reference chord").
        """
        cos = np.cos if ns is None else ns.cos
        sweep = cos(self.sweep_angle_rad(sweep_ratio)) ** (-self.chord_sweep_exponent)
        c0, c1 = self.reference_chord_m, self.extended_reference_chord_m
        return (c0 + (c1 - c0) * span_ratio / SPAN_RATIO_RANGE[1]) * sweep

    # Serialization ----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        data = asdict(self)
        data["provenance"] = dict(self.provenance)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> AircraftParameters:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known - {"format_version", "body_mass_kg"})
        if unknown:
            raise InputError(f"unknown aircraft parameters: {', '.join(unknown)}")
        return cls(**{k: v for k, v in data.items() if k in known})

    def replace(self, **changes) -> AircraftParameters:
        return replace(self, **changes)


def save_parameters(params: AircraftParameters, path: str | Path) -> None:
    """Write a parameter set as JSON, atomically."""
    path = Path(path)
    data = {"format_version": 1, **params.to_dict(), "body_mass_kg": params.body_mass_kg}
    atomic_write(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def load_parameters(path: str | Path | None = None) -> AircraftParameters:
    """Read a parameter set; by default the calibrated set shipped with the package.

    Raises ``ValueError`` naming the file when it is missing, not UTF-8 JSON, not a parameter
    set of format 1, or holds a bad value.
    """
    if path is None:
        where = f"the shipped parameter file {PARAMETER_FILE}"
        text = resources.files("morphsim.data").joinpath(PARAMETER_FILE).read_text()
    else:
        where = f"parameter file {path}"
        try:
            text = Path(path).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise InputError(f"{where} does not exist") from None
        except UnicodeDecodeError as exc:
            raise InputError(f"{where} is not JSON (not UTF-8 text: {exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{where} is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(f"{where} holds a JSON {type(data).__name__}, not a parameter object")
    if data.get("format_version") != 1:
        raise InputError(
            f"{where}: format_version = {data.get('format_version')!r}; the supported format is 1"
        )
    try:
        return AircraftParameters.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: {exc}") from None
