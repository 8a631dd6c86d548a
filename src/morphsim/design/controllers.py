"""The controller design: H-infinity gains, integral sliding surfaces and the SMC surface.

:func:`design_controllers` runs on the design model (:mod:`morphsim.design.model`) and produces
the controller artefact the four control laws and their FMUs read. The deployed gains come from
the frozen-point route (:func:`morphsim.design.frozen.frozen_design`) on the nodes of the LPV
grid, because the two single-Lyapunov routes cannot cover this plant (the route comparison
below); :func:`compare_routes` runs all routes on the full envelope and on the sub-envelope
lambda <= 0.4, where the single-Lyapunov routes are feasible.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from morphsim.aircraft.parameters import AircraftParameters
from morphsim.design import lfr as lfr_mod
from morphsim.design import synthesis as sy
from morphsim.design import tp
from morphsim.design.frozen import SOLVER_THREAD_ENV, FrozenDesign, frozen_design
from morphsim.design.model import DesignConfig, DesignModel, build_design_model, save_design_model
from morphsim.design.sliding import integral_surface, sliding_dynamics_check, smc_surface
from morphsim.design.verify import verify_closed_loops
from morphsim.records import value_equality
from morphsim.util import atomic_write, bilinear_weights

__all__ = [
    "ARTEFACT",
    "COMPARISON_DECAYS",
    "FORMAT_VERSION",
    "SAMPLE_PERIOD_S",
    "SUMMARY",
    "ControllerConfig",
    "ControllerDesign",
    "acceptance_failures",
    "at_decay",
    "compare_routes",
    "design_controllers",
    "design_key",
    "package_versions",
    "save_controller_design",
    "saved_design",
    "verify_flown",
]

ARTEFACT = "controller_design.npz"
SUMMARY = "controller_design.json"
FORMAT_VERSION = 1
#: Controller sample period the pole region is sized for (|s| T <= 0.3 with a 150 rad/s disk).
SAMPLE_PERIOD_S = 0.002


@dataclass(frozen=True)
class ControllerConfig:
    stride: int = 1  # design on every stride-th node of the LPV grid (1: all 41 x 33)
    smc_decay: float = 0.3
    compare: bool = False  # also run the route comparison (adds about a minute)
    workers: int | None = None
    settings: sy.SynthesisSettings = field(default_factory=sy.SynthesisSettings)
    #: Check the flown loop (interpolated gains) on a grid this many times denser per axis
    #: than the design grid and along the paper's morph for each case-2 plant (0: skip).
    verify_factor: int = 4
    #: Damping ratio the flown loop must keep on the dense grid (the nodes are designed with
    #: ``settings.damping``; between them the interpolated gains may lose a little).
    verify_damping: float = 0.3
    path_knots: int = 1001


@value_equality
@dataclass(frozen=True)
class ControllerDesign:
    model: DesignModel
    frozen: FrozenDesign
    gain_table: np.ndarray  # (n1, n2, 2, 7) on the LPV grid
    E_table: np.ndarray  # (n1, n2, 2, 7) integral surfaces on the LPV grid
    smc: object
    settings: sy.SynthesisSettings
    summary: dict


def design_controllers(
    params: AircraftParameters,
    design: DesignConfig | None = None,
    config: ControllerConfig | None = None,
    cache_dir: str | Path | None = None,
    progress=None,
) -> ControllerDesign:
    """Design model, frozen-point H-infinity gains, verification, surfaces.

    ``progress(label, done=None, total=None)``, when given, hears each stage as it starts and
    the count of solved nodes (see :mod:`morphsim.progress`).
    """
    config = config or ControllerConfig()
    settings = config.settings
    say = progress or (lambda *_args: None)
    t0 = time.perf_counter()
    say("design model: LPV samples, TP polytope, LFR (cached on disk after the first run)")
    model = build_design_model(params, design, cache_dir)
    samples = model.samples
    lam, xi = samples.sweep_ratio, samples.span_ratio
    k = config.stride
    frozen = frozen_design(
        lam[::k],
        xi[::k],
        samples.A[::k, ::k],
        samples.B[::k, ::k],
        settings,
        workers=config.workers,
        progress=progress,
    )
    say("checking the gains at every LPV sample; sliding surfaces")
    gains = np.array([[frozen.gain_at(a, b) for b in xi] for a in lam])
    region = {"radius": settings.disk_radius, "damping": settings.damping}
    check = verify_closed_loops(
        samples.A, samples.B, gains, settings.B2, settings.C, settings.gamma_max, region=region
    )
    F = np.eye(2)
    E = integral_surface(samples.A, samples.B, gains, settings.C, F)
    EB = E @ samples.B
    sigma_EB = np.linalg.svd(EB, compute_uv=False)[..., -1]
    vertices = model.tp.vertex_list()
    smc = smc_surface(
        vertices[:, :, :7], vertices[:, :, 7:], decay=config.smc_decay, states=(0, 1, 2, 3, 4)
    )
    sliding = sliding_dynamics_check(smc.S, samples.A, samples.B)
    hinf = check["per_point"]["hinf_norm"]
    finite = np.isfinite(hinf)
    certified = ~frozen.refined
    summary = {
        "route": "frozen",
        # The LMI bound certifies the nodes whose gain the LMI gave; refined nodes are listed
        # with their LMI gamma and their verified norm.
        "gamma_lmi": float(frozen.gamma[certified].max()) if certified.any() else math.nan,
        "gamma_lmi_min": float(frozen.gamma_min[certified].max()) if certified.any() else math.nan,
        "gamma_verified": float(np.max(hinf[finite])) if finite.any() else math.inf,
        "gamma_verified_all_points": float(check["hinf_max"]),
        "gamma_target": settings.gamma_max,
        "points_above_target": int(check["n_above_gamma"]),
        "design_points_above_target": [
            [float(lam[::k][i]), float(xi[::k][j]), float(frozen.verified_norm[i, j])]
            for i, j in np.argwhere(frozen.verified_norm > settings.gamma_max)
        ],
        "refined_nodes": [
            {
                "sweep_ratio": float(lam[::k][i]),
                "span_ratio": float(xi[::k][j]),
                "gamma_lmi": float(frozen.gamma[i, j]),
                "gamma_verified": float(frozen.verified_norm[i, j]),
            }
            for i, j in np.argwhere(frozen.refined)
        ],
        "max_gain_abs": float(np.abs(gains).max()),
        "median_gain_abs": float(np.median(np.abs(gains).max(axis=(2, 3)))),
        "closed_loop_max_real_eig": float(check["max_real"]),
        "closed_loop_not_hurwitz": int(check["n_not_hurwitz"]),
        "closed_loop_max_radius": float(check["max_radius"]),
        "pole_region": {
            "decay_per_s": settings.decay,
            "disk_radius_radps": settings.disk_radius,
            "sample_period_s": SAMPLE_PERIOD_S,
        },
        "outside_pole_region": int(check["n_outside_region"]),
        "min_sigma_EB": float(sigma_EB.min()),
        "min_sigma_EB_at": _at(lam, xi, sigma_EB.argmin(), sigma_EB.shape),
        "smc_worst_sliding_pole": float(sliding.worst_real),
        "smc_unstable_points": int(sliding.n_unstable),
        "smc_min_sigma_SB": float(sliding.min_sigma_SB),
        "lmi_min_relative_margin": float(frozen.lmi_margin),
        "gain_minimization_fallbacks": int((~frozen.gain_minimized).sum()),
        "design_grid": [len(lam[::k]), len(xi[::k])],
        "verification_grid": [len(lam), len(xi)],
        "solve_seconds": frozen.solve_seconds,
        "max_gain_abs_scaled_bound": settings.gain_cap,
    }
    if config.verify_factor:
        summary["verification"] = verify_flown(params, samples, frozen, gains, config, say)
        summary["acceptance_failures"] = acceptance_failures(summary["verification"], config)
    summary["versions"] = package_versions()
    summary["total_seconds"] = time.perf_counter() - t0
    return ControllerDesign(model, frozen, gains, E, smc, settings, summary)


#: The packages whose source decides a design: editing any of their modules invalidates a saved one.
_DESIGN_MODULES = ("numerics.py", "util.py", "checks.py", "errors.py")
_DESIGN_PACKAGES = ("aircraft", "design", "control")


def design_key(
    params: AircraftParameters,
    design: DesignConfig | None = None,
    config: ControllerConfig | None = None,
) -> str:
    """Hash of everything a controller design depends on: the parameter set, both configs
    (but the worker count, which changes only the time), the artefact format, the source of
    :data:`_DESIGN_PACKAGES` and the versions of the numerical packages (LMI solutions move with
    them). Equal keys give the same artefact, so :func:`saved_design` may reuse it."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    parameters = {k: v for k, v in params.to_dict().items() if k != "provenance"}
    settings = {k: v for k, v in asdict(config or ControllerConfig()).items() if k != "workers"}
    for part in (parameters, asdict(design or DesignConfig()), settings, package_versions()):
        h.update(json.dumps(_jsonable(part), sort_keys=True, default=repr).encode())
    h.update(f"format {FORMAT_VERSION}".encode())
    for package in _DESIGN_PACKAGES:
        for source in sorted((root / package).rglob("*.py")):
            h.update(source.relative_to(root).as_posix().encode() + source.read_bytes())
    for name in _DESIGN_MODULES:  # the top-level modules the design's kernels run on
        h.update(name.encode() + (root / name).read_bytes())
    return h.hexdigest()[:20]


def saved_design(out_dir: str | Path, key: str) -> dict | None:
    """The summary of the design saved in ``out_dir`` when it was made with ``key``
    (:func:`design_key`) and its artefact is there; else None (design again)."""
    out = Path(out_dir)
    try:
        summary = json.loads((out / SUMMARY).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("design_key") != key:
        return None
    return summary if (out / ARTEFACT).is_file() else None


def package_versions() -> dict[str, str]:
    """Versions of the packages a design's numbers depend on, and the BLAS thread setting."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("morphsim", "numpy", "scipy", "cvxpy", "clarabel"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    out["solver_threads"] = dict(SOLVER_THREAD_ENV)
    return out


def _band(frozen: FrozenDesign, lam_fine, xi_fine, settings) -> np.ndarray:
    """Dense points in a design cell with a node whose decay the plant forced below the
    setting (the band along the singular curve where the cap bounds what a gain can do)."""
    forced = frozen.decay < settings.decay
    i, _ = bilinear_weights(frozen.sweep_grid, lam_fine)
    j, _ = bilinear_weights(frozen.span_grid, xi_fine)
    cell = forced[:-1, :-1] | forced[1:, :-1] | forced[:-1, 1:] | forced[1:, 1:]
    return cell[i[:, None], j[None, :]].reshape(-1)


def verify_flown(params, samples, frozen, gains, config: ControllerConfig, progress=None) -> dict:
    """The flown-loop checks of :mod:`morphsim.design.flown`, summarized."""
    from morphsim.aircraft.dynamics import PAPER_CASE2
    from morphsim.control.schedule import MorphingSchedule
    from morphsim.design import flown

    settings = config.settings
    t0 = time.perf_counter()
    checks = flown.flown_loops(
        params,
        samples.sweep_ratio,
        samples.span_ratio,
        gains,
        settings.B2,
        settings.C,
        MorphingSchedule(),
        SAMPLE_PERIOD_S,
        PAPER_CASE2,
        factor=config.verify_factor,
        path_knots=config.path_knots,
        workers=config.workers or flown.default_workers(),
        progress=progress,
    )
    zeta, gmax = config.verify_damping, settings.gamma_max
    dense = checks["dense_grid"]
    lam_f, xi_f = flown.dense_points(samples.sweep_ratio, samples.span_ratio, config.verify_factor)
    band = _band(frozen, lam_f, xi_f, settings)
    outside = ~band & np.isfinite(dense.hinf)
    band_h = dense.hinf[band & np.isfinite(dense.hinf)]
    out = {
        "damping_required": zeta,
        "dense_grid": dense.summary(zeta, gmax),
        "band": {
            "definition": "dense points in a design cell with a node whose decay bound fell "
            f"back below {settings.decay} 1/s",
            "points": int(band.sum()),
            "sweep_ratio_range": _range(dense.points[band, 0]),
            "span_ratio_range": _range(dense.points[band, 1]),
            "gamma_max_in_band": float(band_h.max()) if band_h.size else math.nan,
            "gamma_max_outside_band": float(dense.hinf[outside].max()) if outside.any() else 0.0,
            "above_gamma_outside_band": int((dense.hinf[outside] > gmax).sum()),
        },
        "node_decays": {str(d): int((frozen.decay == d).sum()) for d in settings.decays},
        "paths": {
            name[5:]: c.summary(zeta, gmax)
            for name, c in checks.items()
            if name.startswith("path:")
        },
        "seconds": time.perf_counter() - t0,
    }
    return out


def _range(values) -> list[float]:
    return [float(values.min()), float(values.max())] if len(values) else []


def acceptance_failures(verification: dict, config: ControllerConfig) -> list[str]:
    """What the flown loop misses: avoidable instability, damping, gamma outside the band."""
    failures = []
    dense = verification["dense_grid"]
    if dense["unstable_avoidable"]:
        failures.append(
            f"dense grid: {dense['unstable_avoidable']} unstable points where the "
            f"plant allows stability, at {dense['unstable_avoidable_at']}"
        )
    if dense["below_damping"]:
        failures.append(
            f"dense grid: {dense['below_damping']} stable points with damping below "
            f"{config.verify_damping}, at {dense['below_damping_at']}"
        )
    band = verification["band"]
    if band["above_gamma_outside_band"]:
        failures.append(
            f"dense grid: {band['above_gamma_outside_band']} points outside the band "
            f"with gamma > {config.settings.gamma_max:g}"
        )
    for name, path in verification["paths"].items():
        if path["unstable_avoidable"]:
            failures.append(
                f"path, plant {name}: {path['unstable_avoidable']} unstable samples "
                f"where the plant allows stability, at "
                f"{path['unstable_avoidable_at']}"
            )
    return failures


def _at(lam, xi, flat_index, shape) -> list[float]:
    i, j = np.unravel_index(flat_index, shape)
    return [float(lam[i]), float(xi[j])]


#: Decay rates the route comparison runs at besides the deployed one: the one-Lyapunov routes are
#: feasible on lambda <= 0.4 only with a slow decay bound.
COMPARISON_DECAYS = (0.05,)


def compare_routes(model: DesignModel, settings: sy.SynthesisSettings | None = None) -> list[dict]:
    """PDC (common Q) and LFR (scaled small gain) on the envelope and on lambda <= 0.4, at the
    deployed decay bound and at those of COMPARISON_DECAYS (a ``decay_per_s`` column)."""
    settings = settings or sy.SynthesisSettings()
    rows = []
    for decay in sorted({*COMPARISON_DECAYS, settings.decay}):
        for row in _compare_at(model, at_decay(settings, decay)):
            rows.append({"decay_per_s": decay, **row})
    return rows


def at_decay(settings: sy.SynthesisSettings, decay: float) -> sy.SynthesisSettings:
    """``settings`` with the decay bound ``decay`` (1/s) and only the fallbacks below it (the
    settings refuse a fallback at or above the bound)."""
    from dataclasses import replace

    below = tuple(d for d in settings.decay_fallbacks if d < decay)
    return replace(settings, decay=decay, decay_fallbacks=below)


def _compare_at(model: DesignModel, settings: sy.SynthesisSettings) -> list[dict]:
    samples = model.samples
    rows = []
    full = lfr_mod.LFR(
        model.lfr.M11, model.lfr.M12, model.lfr.M21, model.lfr.M22, model.lfr.block_sizes
    )
    for name, upper in (("envelope", 1.0), ("lambda <= 0.4", 0.4)):
        mask = samples.sweep_ratio <= upper + 1e-12
        sub = tp.tp_model(
            samples.system[mask],
            [samples.sweep_ratio[mask], samples.span_ratio],
            keep=model.config.keep,
            hull=model.config.hull,
        )
        V = sub.vertex_list()
        lfr = lfr_mod.normalize_lfr(full, np.array([(0.0, upper), (0.0, 0.8)]))
        for route, run in (
            ("pdc", lambda V=V: sy.pdc_common(V[:, :, :7], V[:, :, 7:], settings)),
            (
                "lfr",
                lambda lfr=lfr: sy.lfr_small_gain(
                    lfr.M11, lfr.M12, lfr.M21, lfr.M22, lfr.block_sizes, settings
                ),
            ),
        ):
            t = time.perf_counter()
            row = {"region": name, "route": route}
            try:
                result = run()
            except sy.SynthesisError as exc:
                row.update(status="infeasible", error=str(exc), seconds=time.perf_counter() - t)
                rows.append(row)
                continue
            A, B = samples.A[mask], samples.B[mask]
            if result.K is not None:
                K = np.broadcast_to(result.K, (*A.shape[:2], 2, 7))
            else:
                K = np.array(
                    [
                        [
                            result.gain_at(sub.flat_weights_at(np.array([a, b])))
                            for b in samples.span_ratio
                        ]
                        for a in samples.sweep_ratio[mask]
                    ]
                )
            check = verify_closed_loops(A, B, K, settings.B2, settings.C, result.gamma)
            row.update(
                status="solved",
                gamma_min=result.gamma_min,
                gamma=result.gamma,
                max_gain_abs=result.max_gain_abs,
                gamma_verified=float(check["hinf_max"]),
                not_hurwitz=int(check["n_not_hurwitz"]),
                seconds=time.perf_counter() - t,
            )
            rows.append(row)
    return rows


def save_controller_design(
    design: ControllerDesign,
    out_dir: str | Path,
    comparison: list[dict] | None = None,
    key: str | None = None,
) -> tuple[Path, Path]:
    """Write the controller artefact (npz) and its summary (JSON) beside the design model;
    ``key`` (:func:`design_key`) goes into the summary, for :func:`saved_design`."""
    out = Path(out_dir)
    save_design_model(design.model, out)
    s = design.model.samples
    settings = design.settings
    vertices = design.model.tp.vertex_list()
    arrays = {
        "format_version": np.array(FORMAT_VERSION),
        "sweep_grid": s.sweep_ratio,
        "span_grid": s.span_ratio,
        "weights_lambda": design.model.tp.weights[0],
        "weights_xi": design.model.tp.weights[1],
        "vertex_A": vertices[:, :, :7],
        "vertex_B": vertices[:, :, 7:],
        "gain_table": design.gain_table,
        "E_table": design.E_table,
        "design_sweep_grid": design.frozen.sweep_grid,
        "design_span_grid": design.frozen.span_grid,
        "design_gains": design.frozen.K,
        "design_gamma": design.frozen.gamma,
        "design_verified_norm": design.frozen.verified_norm,
        "design_refined": design.frozen.refined,
        "design_decay_per_s": design.frozen.decay,
        "smc_surface": design.smc.S,
        "B2": settings.B2,
        "C": settings.C,
        "F": np.eye(2),
        "trim_alpha_rad": np.radians(s.alpha_deg),
        "trim_theta_rad": np.radians(s.alpha_deg),
        "trim_elevator_rad": np.radians(s.elevator_deg),
        "trim_throttle_pct": s.throttle_pct,
        "trimmed": s.trimmed,
    }
    summary = {
        **design.summary,
        "format_version": FORMAT_VERSION,
        "settings": _jsonable(asdict(settings)),
        "route_comparison": comparison or [],
        "design_key": key,
    }
    # The summary last: a design interrupted in between has no key to be reused by.
    (out / SUMMARY).unlink(missing_ok=True)
    npz = atomic_write(out / ARTEFACT, lambda f: np.savez_compressed(f, **arrays))
    js = atomic_write(out / SUMMARY, json.dumps(summary, indent=2))
    return npz, js


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value
