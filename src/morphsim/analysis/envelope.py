"""Trim and open-loop eigenvalue maps over the morphing envelope.

Each grid point is trimmed without the actuator limits (the mathematical trim), so that the maps
also show where trim needs more elevator than the actuator has. The ``control_determinant``
``C_L_alpha C_M_delta_e - C_L_delta_e C_M_alpha`` of eq. (17) changes sign inside the envelope: on
that curve the angle of attack and the elevator have the same lift-to-moment ratio, so trim needs
unbounded deflections near it whatever the mass and wing-area parameters are (a shift of the
moment reference point leaves the determinant unchanged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphsim.aircraft import aerodynamics as aero
from morphsim.aircraft.linearize import nonlinear_jacobians
from morphsim.aircraft.parameters import SPAN_RATIO_RANGE, SWEEP_RATIO_RANGE, AircraftParameters
from morphsim.aircraft.trim import TrimError, trim
from morphsim.analysis.figures import save_png, subplots
from morphsim.records import value_equality

__all__ = [
    "EnvelopeMaps",
    "control_determinant",
    "envelope_maps",
    "plot_eigenvalue_map",
    "plot_trim_maps",
    "singular_curve_report",
]


@value_equality
@dataclass(frozen=True)
class EnvelopeMaps:
    """Arrays over a (lambda, xi) grid, indexed [i_lambda, j_xi]; angles in degrees."""

    sweep_ratio: np.ndarray
    span_ratio: np.ndarray
    alpha_deg: np.ndarray
    elevator_deg: np.ndarray
    throttle_pct: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    within_limits: np.ndarray
    eigenvalues: np.ndarray  # (n_lambda, n_xi, 5) complex, of the 5-state nonlinear Jacobian
    control_determinant: np.ndarray  # per deg^2
    elevator_limits_deg: tuple[float, float]

    @property
    def max_real_eigenvalue(self) -> np.ndarray:
        return self.eigenvalues.real.max(axis=-1)

    @property
    def short_period_real(self) -> np.ndarray:
        """Largest real part of the two fastest eigenvalues (the short-period pair).

        The other three (phugoid and the near-zero altitude mode of the density gradient) stay
        within a few hundredths of the imaginary axis everywhere.
        """
        order = np.argsort(-np.abs(np.nan_to_num(self.eigenvalues)), axis=-1)
        fastest = np.take_along_axis(self.eigenvalues, order[..., :2], axis=-1)
        return fastest.real.max(axis=-1)

    def summary(self) -> dict:
        n = self.converged.size
        bad = np.argwhere(~self.within_limits)
        unstable = self.max_real_eigenvalue > 1e-9
        ok = self.within_limits
        return {
            "grid": [len(self.sweep_ratio), len(self.span_ratio)],
            "points": int(n),
            "trim_converged": int(self.converged.sum()),
            "max_residual": float(np.nanmax(self.residual)),
            "within_actuator_limits": int(ok.sum()),
            "outside_limits": [
                [
                    float(self.sweep_ratio[i]),
                    float(self.span_ratio[j]),
                    round(float(self.elevator_deg[i, j]), 3),
                ]
                for i, j in bad
            ],
            "elevator_limits_deg": list(self.elevator_limits_deg),
            "alpha_deg_range_in_limits": _range(self.alpha_deg[ok]),
            "elevator_deg_range_in_limits": _range(self.elevator_deg[ok]),
            "throttle_pct_range_in_limits": _range(self.throttle_pct[ok]),
            "open_loop_unstable_points": int(unstable.sum()),
            "open_loop_unstable_in_limits": int((unstable & ok).sum()),
            "max_real_eigenvalue_in_limits": float(self.max_real_eigenvalue[ok].max()),
            "short_period_unstable_in_limits": int(((self.short_period_real > 0) & ok).sum()),
            "lowest_unstable_sweep_ratio_at_xi0": _lowest_unstable(self, unstable),
            "control_determinant_sign_change": bool(
                self.control_determinant.min() < 0.0 < self.control_determinant.max()
            ),
        }


def _range(values: np.ndarray) -> list[float]:
    return [float(values.min()), float(values.max())] if values.size else []


def _lowest_unstable(maps: EnvelopeMaps, unstable: np.ndarray) -> float | None:
    column = np.flatnonzero(unstable[:, 0] & maps.within_limits[:, 0])
    return float(maps.sweep_ratio[column[0]]) if column.size else None


def envelope_maps(params: AircraftParameters, n_sweep: int = 21, n_span: int = 17) -> EnvelopeMaps:
    """Trim (without actuator limits) and linearize on an ``n_sweep`` x ``n_span`` grid."""
    lam = np.linspace(*SWEEP_RATIO_RANGE, n_sweep)
    xi = np.linspace(*SPAN_RATIO_RANGE, n_span)
    shape = (n_sweep, n_span)
    alpha, elevator, throttle, residual = (np.full(shape, np.nan) for _ in range(4))
    converged = np.zeros(shape, bool)
    eig = np.full((*shape, 5), np.nan + 0j)
    det = np.empty(shape)
    for i, l_ in enumerate(lam):
        for j, x_ in enumerate(xi):
            d = aero.derivatives(l_, x_)
            det[i, j] = d.CL_alpha * d.CM_elevator - d.CL_elevator * d.CM_alpha
            try:
                point = trim(params, l_, x_, check_limits=False)
            except TrimError:
                continue
            converged[i, j] = True
            alpha[i, j] = math.degrees(point.alpha_rad)
            elevator[i, j] = math.degrees(point.elevator_rad)
            throttle[i, j] = point.throttle_pct
            residual[i, j] = point.residual
            eig[i, j] = np.linalg.eigvals(nonlinear_jacobians(point, params)[0])
    limits = (params.elevator_min_deg, params.elevator_max_deg)
    within = (
        converged
        & (elevator >= limits[0])
        & (elevator <= limits[1])
        & (throttle >= params.throttle_min_pct)
        & (throttle <= params.throttle_max_pct)
    )
    return EnvelopeMaps(
        lam, xi, alpha, elevator, throttle, residual, converged, within, eig, det, limits
    )


def _axes_grid(ncols: int, width: float = 4.6):
    plt, fig, axes = subplots(1, ncols, width, 4.0)
    return plt, fig, axes[0]


def _mark_singular_curve(ax, maps: EnvelopeMaps) -> None:
    ax.contour(
        maps.span_ratio,
        maps.sweep_ratio,
        maps.control_determinant,
        levels=[0.0],
        colors="k",
        linestyles="--",
        linewidths=1.0,
    )
    bad = ~maps.within_limits
    X, L = np.meshgrid(maps.span_ratio, maps.sweep_ratio)
    ax.plot(X[bad], L[bad], "x", color="red", ms=5, label="trim outside limits")
    ax.set_xlabel("span ratio xi")
    ax.set_ylabel("sweep ratio lambda")


def plot_trim_maps(maps: EnvelopeMaps, path: str | Path) -> Path:
    """Trim alpha, elevator and throttle over the envelope (PNG)."""
    plt, fig, axes = _axes_grid(3)
    ok = maps.within_limits
    for ax, data, title in zip(
        axes,
        (maps.alpha_deg, maps.elevator_deg, maps.throttle_pct),
        ("trim alpha (deg)", "trim elevator (deg)", "trim throttle (%)"),
        strict=True,
    ):
        shown = np.where(ok, data, np.nan)
        mesh = ax.pcolormesh(maps.span_ratio, maps.sweep_ratio, shown, shading="nearest")
        fig.colorbar(mesh, ax=ax)
        _mark_singular_curve(ax, maps)
        ax.set_title(title)
    axes[0].legend(loc="lower left", fontsize=7)
    fig.suptitle(
        "Level-flight trim at V0 = 170.15 m/s, h0 = 9144 m; dashed: "
        "C_La C_Mde = C_Lde C_Ma (eq. 17)",
        fontsize=9,
    )
    return save_png(plt, fig, path)


def plot_eigenvalue_map(maps: EnvelopeMaps, path: str | Path) -> Path:
    """Open-loop eigenvalues: the largest real part over the envelope, and the root locus."""
    plt, fig, axes = _axes_grid(2, width=5.2)
    ok = maps.within_limits
    top = np.where(ok, maps.short_period_real, np.nan)
    bound = np.nanmax(np.abs(top))
    mesh = axes[0].pcolormesh(
        maps.span_ratio,
        maps.sweep_ratio,
        top,
        shading="nearest",
        cmap="coolwarm",
        vmin=-bound,
        vmax=bound,
    )
    fig.colorbar(mesh, ax=axes[0])
    axes[0].contour(maps.span_ratio, maps.sweep_ratio, top, levels=[0.0], colors="g")
    _mark_singular_curve(axes[0], maps)
    axes[0].set_title("short period: max Re(eigenvalue), 1/s (green: 0)")
    L = np.broadcast_to(maps.sweep_ratio[:, None, None], maps.eigenvalues.shape)
    ev, col = maps.eigenvalues[ok], L[ok]
    sc = axes[1].scatter(ev.real.ravel(), ev.imag.ravel(), c=col.ravel(), s=6, cmap="viridis")
    fig.colorbar(sc, ax=axes[1], label="sweep ratio lambda")
    axes[1].axvline(0.0, color="k", lw=0.8)
    axes[1].set_xlabel("Re (1/s)")
    axes[1].set_ylabel("Im (rad/s)")
    axes[1].set_title("open-loop eigenvalues (5-state), trims within limits")
    return save_png(plt, fig, path)


def control_determinant(sweep_ratio: float, span_ratio: float) -> float:
    """C_L_alpha C_M_delta_e - C_L_delta_e C_M_alpha of eq. (17), per deg^2."""
    d = aero.derivatives(sweep_ratio, span_ratio)
    return d.CL_alpha * d.CM_elevator - d.CL_elevator * d.CM_alpha


def singular_curve_report(params: AircraftParameters, n_points: int = 9) -> list[dict]:
    """What trim would need on the curve where :func:`control_determinant` vanishes.

    With q = 0 and theta = alpha the trim equations are, at small angles, lift = weight and the
    pitch balance ``Q S cbar C_M = -g (b m_t + e)``. On the curve the alpha and elevator columns of
    ``[C_L; C_M]`` are parallel, so a bounded trim exists only if ``C_M,req - C_M0 =
    (C_M_de / C_L_de)(C_L,req - C_L0)``. For each xi this returns the curve's lambda, the moment
    coefficient that compatibility needs, the one the model's masses and chord give, and the chord
    that would make them equal (``None`` when it would need a positive C_M, which non-negative
    masses cannot give), or the wing area that would, at the model's chord.
    """
    from scipy.optimize import brentq

    from morphsim.aircraft.atmosphere import dynamic_pressure
    from morphsim.aircraft.dynamics import NOMINAL, MorphingState, mass_properties
    from morphsim.aircraft.trim import H0_M, V0_MPS

    Q = float(dynamic_pressure(V0_MPS, H0_M))
    g, b = params.gravity_mps2, params.body_cg_offset_m
    rows = []
    for xi in np.linspace(*SPAN_RATIO_RANGE, n_points):
        lo, hi = SWEEP_RATIO_RANGE
        if control_determinant(lo, xi) * control_determinant(hi, xi) > 0:
            continue
        lam = brentq(control_determinant, lo, hi, args=(xi,), xtol=1e-12)
        d = aero.derivatives(lam, xi)
        S, cbar = params.wing_area_m2(lam, xi), params.mean_chord_m(lam, xi)
        bodies = mass_properties(params, MorphingState.frozen(lam, xi), NOMINAL)
        cl_req = bodies.m_t * g / (Q * S)
        ratio = d.CM_elevator / d.CL_elevator
        cm_compatible = d.CM_0 + ratio * (cl_req - d.CL_0)
        moment_mass = g * (b * bodies.m_t + bodies.e)  # > 0 for non-negative masses
        rows.append(
            {
                "span_ratio": float(xi),
                "sweep_ratio": float(lam),
                "CL_required": float(cl_req),
                "CM_needed_for_bounded_trim": float(cm_compatible),
                "CM_from_masses_and_chord": float(-moment_mass / (Q * S * cbar)),
                "chord_needed_m": (
                    float(-moment_mass / (Q * S * cm_compatible)) if cm_compatible < 0 else None
                ),
                "model_chord_m": float(cbar),
                # The same condition solved for the area instead, at the model's chord.
                "area_needed_m2": float(
                    (-moment_mass / cbar - ratio * bodies.m_t * g) / (Q * (d.CM_0 - ratio * d.CL_0))
                ),
                "model_area_m2": float(S),
            }
        )
    return rows
