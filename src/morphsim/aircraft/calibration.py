"""Calibration of the unpublished aircraft parameters against every published number.

The paper prints the equations of motion and the aerodynamics, but not the masses, inertias or wing
area and chord laws. This module fits them, within physically plausible bounds, to the paper's
Table 3 trims, the nominal linearization (A.1)-(A.2) (the LPV model at lambda = xi = 0) and
T_dT / m_t = 0.1425, by bounded weighted least squares from a fixed starting point, so that
rerunning it reproduces the shipped parameter file.

Each target's residual is ``(model - published) / tolerance``. Targets that the equations cannot
reconcile with the others (see :data:`TARGETS`, ``fitted=False``) are reported but not fitted,
and :func:`consistency_report` shows why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from morphsim.aircraft.aerodynamics import derivatives
from morphsim.aircraft.atmosphere import dynamic_pressure
from morphsim.aircraft.dynamics import MorphingState, state_derivative
from morphsim.aircraft.linearize import augment, nonlinear_jacobians
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import H0_M, V0_MPS, TrimError, trim

__all__ = [
    "FREE",
    "STRUCTURAL",
    "TABLE3_SHAPES",
    "TARGETS",
    "Target",
    "calibrate",
    "comparison_table",
    "consistency_report",
    "fields_of",
    "model_values",
    "plate_inertias",
    "residuals",
    "variables_of",
    "with_values",
]

TABLE3_SHAPES = {"table3_a": (0.0, 0.8), "table3_b": (1.0, 0.0)}


@dataclass(frozen=True)
class Target:
    """One published number. ``key`` names what the model computes (see :func:`model_values`)."""

    key: str
    published: float
    tolerance: float
    source: str
    stage: int = 1  # 1: fitted first; 2: fitted after, with the stage-2 parameters; 0: not fitted
    note: str = ""

    @property
    def fitted(self) -> bool:
        return self.stage > 0


# Tolerances: the acceptance bands for the trim; 2 % for the nonzero dynamic entries of (A.1)-(A.2).
TARGETS: tuple[Target, ...] = (
    Target("table3_a.alpha_deg", -0.99, 0.1, "Table 3, (0, 0.8)"),
    Target("table3_a.elevator_deg", 2.16, 0.3, "Table 3, (0, 0.8)"),
    Target("table3_a.throttle_pct", 16.75, 0.5, "Table 3, (0, 0.8)"),
    Target("table3_b.alpha_deg", -1.29, 0.1, "Table 3, (1, 0)", stage=2),
    Target("table3_b.elevator_deg", -2.00, 0.3, "Table 3, (1, 0)", stage=2),
    Target("table3_b.throttle_pct", 12.65, 0.5, "Table 3, (1, 0)", stage=2),
    Target("A11", -0.0229, 0.02 * 0.0229, "(A.1)"),
    Target(
        "A12",
        4.5881,
        0.02 * 4.5881,
        "(A.1)",
        stage=0,
        note="needs Q S = 5.9e4 N through C_D_alpha; A11, A22 and B21 need 7e4 N",
    ),
    Target("A22", -2.5832, 0.02 * 2.5832, "(A.1)"),
    Target("A32", -24.3367, 0.02 * 24.3367, "(A.1)"),
    Target("B11", 0.0191, 0.02 * 0.0191, "(A.2)"),
    Target("B21", -0.1189, 0.02 * 0.1189, "(A.2)"),
    Target("B31", -14.3633, 0.02 * 14.3633, "(A.2)"),
    Target("B12", 0.1425, 0.0005, "(A.2) and T_dT / m_t"),
)

#: Structural entries of (A.1), exact for any parameters: published value, the model's exact form.
STRUCTURAL = {
    "A13": (0.0, "0"),
    "A14": (-9.8, "-g"),
    "A21": (0.0, "-2 g / V0^2 (paper prints 0)"),
    "A23": (1.0, "1"),
    "A33": (0.0, "0 (no pitch damping in eq. 17)"),
    "A43": (1.0, "1"),
    "A52": (-170.0, "-V0"),
    "A54": (170.0, "V0"),
    "A61": (1.0, "1"),
    "A75": (1.0, "1"),
}

#: Fit variables: (start, lower bound, upper bound, stage). Stage 1 sets what the consistent
#: targets constrain; stage 2 then uses only what they leave free for Table 3's (1, 0) column.
FREE = {
    "wing_mass_kg": (50.0, 15.0, 100.0, 1),  # m_1 + m_2, one side
    "body_inertia_kgm2": (2000.0, 500.0, 5000.0, 1),
    "inner_chord_m": (2.1, 0.5, 3.5, 1),
    "outer_chord_m": (1.6, 0.3, 3.0, 1),
    "reference_chord_m": (1.5, 0.5, 2.5, 1),
    "extended_reference_chord_m": (1.5, 0.5, 2.5, 1),
    "outer_mass_share": (0.4, 0.1, 0.6, 2),  # m_2 / (m_1 + m_2)
    "area_sweep_exponent": (0.5, 0.0, 1.0, 2),
    "chord_sweep_exponent": (0.0, -1.0, 1.0, 2),
}


def fields_of(variables: dict[str, float]) -> dict[str, float]:
    """Parameter-file fields from fit variables."""
    out = dict(variables)
    wing = out.pop("wing_mass_kg", None)
    share = out.pop("outer_mass_share", None)
    if wing is not None and share is not None:
        out["inner_wing_mass_kg"] = wing * (1.0 - share)
        out["outer_wing_mass_kg"] = wing * share
    return out


def variables_of(params: AircraftParameters) -> dict[str, float]:
    """Fit variables of a parameter set (inverse of :func:`fields_of`)."""
    wing = params.inner_wing_mass_kg + params.outer_wing_mass_kg
    out = {n: getattr(params, n) for n in FREE if hasattr(params, n)}
    out.update(wing_mass_kg=wing, outer_mass_share=params.outer_wing_mass_kg / wing)
    return out


def plate_inertias(params: AircraftParameters) -> dict[str, float]:
    """J_2, J_3 of uniform rectangular panels: m (span^2 - chord^2) / 12.

    They enter only the morphing terms and the swept pitch inertia, which no published number
    constrains, so they follow from the masses and the geometry instead of being fitted.
    """
    return {
        "inner_wing_inertia_kgm2": max(
            0.0,
            params.inner_wing_mass_kg
            * (params.inner_wing_length_m**2 - params.inner_chord_m**2)
            / 12.0,
        ),
        "outer_wing_inertia_kgm2": max(
            0.0,
            params.outer_wing_mass_kg
            * (params.outer_wing_length_m**2 - params.outer_chord_m**2)
            / 12.0,
        ),
    }


def with_values(base: AircraftParameters, variables: dict[str, float]) -> AircraftParameters:
    params = base.replace(**fields_of({**variables_of(base), **variables}))
    return params.replace(**plate_inertias(params))


def model_values(params: AircraftParameters) -> dict[str, float]:
    """Everything the targets compare against: Table 3 trims and A, B at (0, 0)."""
    out: dict[str, float] = {}
    for name, shape in TABLE3_SHAPES.items():
        point = trim(params, *shape, check_limits=False).summary()
        for key in ("alpha_deg", "elevator_deg", "throttle_pct"):
            out[f"{name}.{key}"] = point[key]
    A, B = augment(*nonlinear_jacobians(trim(params, 0.0, 0.0, check_limits=False), params))
    for i in range(7):
        for j in range(7):
            out[f"A{i + 1}{j + 1}"] = float(A[i, j])
        for j in range(2):
            out[f"B{i + 1}{j + 1}"] = float(B[i, j])
    return out


def residuals(params: AircraftParameters, stages: tuple[int, ...] = (1,)) -> np.ndarray:
    """Weighted residuals of the targets of the given stages."""
    values = model_values(params)
    return np.array(
        [(values[t.key] - t.published) / t.tolerance for t in TARGETS if t.stage in stages]
    )


def _fit_stage(base: AircraftParameters, stage: int) -> tuple[AircraftParameters, dict]:
    names = [n for n, spec in FREE.items() if spec[3] == stage]
    lower = np.array([FREE[n][1] for n in names])
    upper = np.array([FREE[n][2] for n in names])
    scale = upper - lower
    z0 = (np.array([FREE[n][0] for n in names]) - lower) / scale
    n_targets = sum(t.stage == stage for t in TARGETS)

    def params_of(z):
        return with_values(base, dict(zip(names, lower + z * scale, strict=True)))

    def fun(z):
        try:
            return residuals(params_of(z), (stage,))
        except (TrimError, ValueError, np.linalg.LinAlgError):
            return np.full(n_targets, 1e6)

    result = least_squares(
        fun, z0, bounds=(0.0, 1.0), xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000
    )
    values = lower + result.x * scale
    return params_of(result.x), {
        "variables": dict(zip(names, values.tolist(), strict=True)),
        "bounds": {n: [FREE[n][1], FREE[n][2]] for n in names},
        "at_bound": [n for n, z in zip(names, result.x, strict=True) if min(z, 1 - z) < 1e-6],
        "cost": float(result.cost),
        "status": int(result.status),
        "nfev": int(result.nfev),
    }


def calibrate(base: AircraftParameters | None = None) -> AircraftParameters:
    """Fit :data:`FREE` to :data:`TARGETS`, stage by stage; the report goes in ``provenance``.

    Stage 1 fits the targets the equations can satisfy together; stage 2 fits Table 3's (1, 0)
    column, which contradicts the equations (see :func:`consistency_report`), with only the
    parameters stage 1 leaves free, so that its compromise cannot spoil the consistent fit.
    """
    params = with_values(base or AircraftParameters(), {n: s[0] for n, s in FREE.items()})
    report = {
        "method": "scipy.optimize.least_squares (trf), bounded; "
        "residual = (model - published) / tolerance"
    }
    for stage in (1, 2):
        params, report[f"stage_{stage}"] = _fit_stage(params, stage)
    return params.replace(provenance=report)


def comparison_table(params: AircraftParameters) -> list[dict]:
    """Each published number beside the model's value and the residual."""
    values = model_values(params)
    rows = []
    for t in TARGETS:
        v = values[t.key]
        rows.append(
            {
                "key": t.key,
                "source": t.source,
                "published": t.published,
                "model": v,
                "error": v - t.published,
                "relative_error": (v - t.published) / t.published if t.published else math.nan,
                "within_tolerance": abs(v - t.published) <= t.tolerance,
                "fitted": t.fitted,
                "note": t.note,
            }
        )
    for key, (published, form) in STRUCTURAL.items():
        v = values[key]
        rows.append(
            {
                "key": key,
                "source": "(A.1), structural",
                "published": published,
                "model": v,
                "error": v - published,
                "relative_error": (v - published) / published if published else math.nan,
                "within_tolerance": None,
                "fitted": False,
                "note": f"exact: {form}",
            }
        )
    return rows


def consistency_report(params: AircraftParameters) -> dict:
    """The arithmetic behind the targets that cannot all hold.

    * (A.1): Q S at (0, 0) implied by A12 (drag slope), A22 (lift slope) and B21 (elevator lift),
      each neglecting the small mass-matrix coupling through e.
    * Table 3 (1, 0): the aero moment coefficient at the published alpha and elevator, against the
      sign that trim needs when all masses are non-negative.
    """
    g, m, V = params.gravity_mps2, params.mass_total_kg, V0_MPS
    Q = float(dynamic_pressure(V, H0_M))
    d00 = derivatives(0.0, 0.0)
    point = trim(params, 0.0, 0.0, check_limits=False)
    per_rad = 180.0 / math.pi
    T = params.thrust_per_throttle_N * point.throttle_pct
    qs_a12 = (g - 4.5881 - T * math.sin(point.alpha_rad) / m) * m / (d00.CD_alpha * per_rad)
    qs_a22 = (2.5832 * m * V - T * math.cos(point.alpha_rad)) / (d00.CL_alpha * per_rad)
    qs_b21 = 0.1189 * m * V / (d00.CL_elevator * per_rad)
    d10 = derivatives(1.0, 0.0)
    cm_10 = d10.CM_0 + d10.CM_alpha * -1.29 + d10.CM_elevator * -2.00
    cd_10 = d10.CD_0 + d10.CD_alpha * -1.29
    cl_10 = d10.CL_0 + d10.CL_alpha * -1.29 + d10.CL_elevator * -2.00
    qs_lift_10 = m * g / cl_10
    # Pitch balance F3 = 0 at the published (1, 0) trim: b (L cos a + D sin a) + M + g e cos a = 0
    # gives the first moment e it needs; non-negative masses allow only e >= -m_t b.
    # Q S from the lift balance, and the model's chord.
    a10 = math.radians(-1.29)
    lift, drag = qs_lift_10 * cl_10, qs_lift_10 * cd_10
    moment = qs_lift_10 * params.mean_chord_m(1.0, 0.0) * cm_10
    b = params.body_cg_offset_m
    e_needed = -(b * (lift * math.cos(a10) + drag * math.sin(a10)) + moment) / (g * math.cos(a10))
    state = np.array([V, a10, 0.0, a10, H0_M])
    xdot = state_derivative(state, math.radians(-2.0), 12.65, params, MorphingState.frozen(1, 0))
    return {
        "dynamic_pressure_Pa": Q,
        "QS_00_from_A12_N": qs_a12,
        "QS_00_from_A22_N": qs_a22,
        "QS_00_from_B21_N": qs_b21,
        "QS_00_model_N": Q * params.wing_area_m2(0.0, 0.0),
        "CD_alpha_00_needed_by_A12_per_deg": (g - 4.5881) * m / (qs_a22 * per_rad),
        "table3_b_CM_at_published_trim": cm_10,
        "table3_b_QS_from_lift_N": qs_lift_10,
        "table3_b_throttle_from_drag_pct": qs_lift_10 * cd_10 / params.thrust_per_throttle_N,
        "table3_b_CM_sign_needed": "<= 0 (b L + g e > 0 when m_b, m_1, m_2 >= 0)",
        "table3_b_first_moment_needed_kgm": e_needed,
        "table3_b_first_moment_min_nonneg_masses_kgm": -m * b,
        "table3_b_model_xdot_at_published_trim": xdot[:3].tolist(),
    }
