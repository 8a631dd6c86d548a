"""The paper's open-loop check: nonlinear and linearized responses from the same perturbation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.simulate import OpenLoopCheck, open_loop_check
from morphsim.analysis.figures import save_png, subplots

__all__ = ["CASES", "DEVIATION", "STATE_LABELS", "plot", "run_cases", "summary"]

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
