"""The paper's open-loop check: nonlinear and linearized responses from the same perturbation."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.simulate import OpenLoopCheck, open_loop_check
from morphsim.analysis.figures import save_png, subplots
from morphsim.records import value_equality
from morphsim.util import DEG

__all__ = [
    "CASES",
    "DEVIATION",
    "FMU_AGREEMENT",
    "STATE_LABELS",
    "FmuOpenLoop",
    "fmu_cases",
    "fmu_disagreements",
    "plot",
    "run_cases",
    "summary",
]

#: Shapes and horizons (s): 10 s where the short period is stable, 1 s where it diverges.
CASES: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, 10.0),
    (0.0, 0.8, 10.0),
    (0.5, 0.4, 10.0),
    (0.9, 0.0, 1.0),
    (1.0, 0.0, 1.0),
)
#: Initial deviation [dV, dalpha, dq, dtheta, dh]: 1 m/s and 0.5 deg.
DEVIATION = np.array([1.0, math.radians(0.5), 0.0, 0.0, 0.0])
STATE_LABELS = ("V", "alpha", "q", "theta", "h")


def run_cases(params: AircraftParameters, dt_s: float = 0.01) -> list[OpenLoopCheck]:
    return [
        open_loop_check(params, lam, xi, DEVIATION, horizon, dt_s) for lam, xi, horizon in CASES
    ]


#: The aircraft FMUs' outputs, in the state's order.
_OUTPUTS = ("V_mps", "alpha_deg", "q_degps", "theta_deg", "h_m")


@value_equality
@dataclass(frozen=True)
class FmuOpenLoop:
    """The open-loop check through the FMUs at one shape: MorphingAircraft against
    MorphingAircraftLPV from the same deviation, the trim controls held.

    ``nonlinear`` and ``lpv`` are the outputs' deviations from the trim (m/s, deg, deg/s, deg,
    m) at ``times``; ``relative_error`` is ``max |nonlinear - lpv| / max |nonlinear|`` per
    state, the figure :func:`summary` gives for the in-process check.
    """

    sweep_ratio: float
    span_ratio: float
    times: np.ndarray
    nonlinear: np.ndarray
    lpv: np.ndarray

    @property
    def relative_error(self) -> np.ndarray:
        return np.abs(self.nonlinear - self.lpv).max(axis=0) / np.abs(self.nonlinear).max(axis=0)


def fmu_cases(
    params: AircraftParameters, fmu_dir: str | Path, dt_s: float = 0.01
) -> list[FmuOpenLoop]:
    """:data:`CASES` through the two aircraft FMUs in ``fmu_dir`` (fmpy): each starts at the
    shape's trim plus :data:`DEVIATION` (its ``initial_d*`` parameters), with the trim's
    controls on its inputs and ``max_substep_s = dt_s``, and runs the horizon at ``dt_s``."""
    from fmpy import simulate_fmu

    from morphsim.aircraft.trim import operating_point

    out = []
    to_outputs = np.array([1.0, 1.0 / DEG, 1.0 / DEG, 1.0 / DEG, 1.0])  # SI to m/s, deg, m
    deviation = to_outputs * DEVIATION
    for lam, xi, horizon in CASES:
        point = operating_point(params, lam, xi)
        start = {
            "initial_sweep_ratio": lam, "initial_span_ratio": xi, "sweep_ratio": lam,
            "span_ratio": xi, "elevator_deg": point.elevator_rad / DEG,
            "throttle_pct": point.throttle_pct, "max_substep_s": dt_s,
            **{f"initial_d{name}": float(d) for name, d in zip(_OUTPUTS, deviation, strict=True)},
        }  # fmt: skip
        trim = point.state * to_outputs
        runs = []
        for model in ("MorphingAircraft", "MorphingAircraftLPV"):
            r = simulate_fmu(str(Path(fmu_dir) / f"{model}.fmu"), stop_time=horizon,
                             step_size=dt_s, output_interval=dt_s, start_values=start,
                             output=list(_OUTPUTS))  # fmt: skip
            runs.append(np.column_stack([r[name] for name in _OUTPUTS]) - trim)
        out.append(FmuOpenLoop(lam, xi, np.asarray(r["time"]), runs[0], runs[1]))
    return out


#: How far a figure through the FMUs may lie from the in-process one (a fraction of the state's
#: largest deviation): they integrate the same models on the same grid, the FMUs in their
#: output units and with the LPV plant's bilinear tables, the in-process check exactly.
FMU_AGREEMENT = 2e-4


def fmu_disagreements(
    checks: list[OpenLoopCheck], through: list[FmuOpenLoop], tol: float = FMU_AGREEMENT
) -> list[str]:
    """Every figure of ``through`` (:func:`fmu_cases`) farther than ``tol`` from the same
    figure of ``checks`` (:func:`run_cases`), named by shape and state; empty when all agree."""
    out = []
    for core, fmus in zip(checks, through, strict=True):
        for label, a, b in zip(STATE_LABELS, fmus.relative_error, core.relative_error,
                               strict=True):  # fmt: skip
            if not abs(a - b) <= tol:
                out.append(
                    f"({fmus.sweep_ratio:.2f}, {fmus.span_ratio:.2f}) {label}: through the FMUs "
                    f"{100 * a:.3f} %, in process {100 * b:.3f} % (tolerance {100 * tol:g} %)"
                )
    return out


def summary(checks: list[OpenLoopCheck]) -> list[dict]:
    """Per case: shape, horizon, max |error| (SI, angles in deg) and error / max deviation."""
    rows = []
    for check in checks:
        p = check.trim_point
        err = check.max_abs_error.copy()
        err[1:4] = np.degrees(err[1:4])
        rows.append(
            {
                "sweep_ratio": p.sweep_ratio,
                "span_ratio": p.span_ratio,
                "horizon_s": float(check.times[-1]),
                "max_abs_error": dict(zip(STATE_LABELS, err.tolist(), strict=True)),
                "relative_error": dict(
                    zip(STATE_LABELS, check.relative_error.tolist(), strict=True)
                ),
            }
        )
    return rows


def plot(checks: list[OpenLoopCheck], path: str | Path) -> Path:
    """Alpha and V deviations, nonlinear (solid) against linear (dashed), per case (PNG)."""
    plt, fig, axes = subplots(2, len(checks), 3.2, 2.5)
    for k, check in enumerate(checks):
        p = check.trim_point
        for row, (index, scale, label) in enumerate(
            ((1, 180 / math.pi, "dalpha (deg)"), (0, 1.0, "dV (m/s)"))
        ):
            ax = axes[row, k]
            ax.plot(check.times, scale * check.nonlinear[:, index], label="nonlinear")
            ax.plot(check.times, scale * check.linear[:, index], "--", label="linear")
            ax.set_ylabel(label)
            ax.set_xlabel("t (s)")
        axes[0, k].set_title(f"(lambda, xi) = ({p.sweep_ratio:g}, {p.span_ratio:g})", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    return save_png(plt, fig, path, dpi=120)
