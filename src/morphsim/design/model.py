"""The design model: LPV samples, the TP polytope and the LFR, validated and serialized.

:func:`build_design_model` runs the model side of the control-design pipeline (paper Sections
III.B-C) on the aircraft's linearizer and checks every product against fresh Jacobians at points
that were not used to build it: 2000 random points and the grid offset by half a step.
:func:`save_design_model` writes one ``.npz`` artefact and a JSON summary that the synthesis step
and the controller FMUs read back with :func:`load_design_model`, which needs only numpy.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from morphsim.aircraft.parameters import SPAN_RATIO_RANGE, SWEEP_RATIO_RANGE, AircraftParameters
from morphsim.design import lfr as lfr_mod
from morphsim.design import lpv, polyfit, tp
from morphsim.design.controllability import controllability
from morphsim.design.wellposed import well_posedness
from morphsim.errors import InputError
from morphsim.records import value_equality
from morphsim.util import atomic_write

__all__ = [
    "ARTEFACT",
    "BOUNDS",
    "C_OUTPUT",
    "PARAMETER_NAMES",
    "SUMMARY",
    "DesignArtefact",
    "DesignConfig",
    "DesignModel",
    "build_design_model",
    "load_design_model",
    "save_design_model",
    "validation_points",
]

#: The paper's output matrix of eq. (21): the two error integrals; D = 0.
C_OUTPUT = np.zeros((2, 7))
C_OUTPUT[0, 5] = C_OUTPUT[1, 6] = 1.0
BOUNDS = np.array([SWEEP_RATIO_RANGE, SPAN_RATIO_RANGE])
PARAMETER_NAMES = ("lambda", "xi")
ARTEFACT = "design_model.npz"
SUMMARY = "design_model.json"


@dataclass(frozen=True)
class DesignConfig:
    """Choices of the design model; the defaults give the paper's 4 x 3 = 12 vertices.

    ``fit_degrees`` are the polynomial degrees in (lambda, xi) of the LFR fit; with
    ``per_entry_degrees`` each entry gets the lowest degrees that fit it as well
    (:func:`morphsim.design.polyfit.fit_polynomial_per_entry`), which keeps the LFR small.
    ``constant_tol``: entries of [A B] whose range over the envelope is below this fraction of
    max |[A B]| (the density-gradient entries A15, A25, A35 and A21, about 1e-4 and less) are
    fitted as constants, so they do not cost LFR blocks.
    """

    n_sweep: int = 41
    n_span: int = 33
    keep: tuple[int, int] = (4, 3)
    hull: str = "minvol"
    fit_degrees: tuple[int, int] = (4, 4)
    per_entry_degrees: bool = True
    constant_tol: float = 1e-6
    n_random: int = 2000
    seed: int = 0

    def __post_init__(self) -> None:
        lpv.check_grid(self.n_sweep, self.n_span)
        if self.hull not in tp.HULLS:
            raise InputError(f"unknown hull type {self.hull!r}; valid: {', '.join(tp.HULLS)}")
        if len(self.fit_degrees) != 2 or min(self.fit_degrees) < 0:
            raise InputError(f"fit degrees {self.fit_degrees!r} must be two integers >= 0")
        if self.n_random < 0:
            raise InputError(f"n_random = {self.n_random!r} must be >= 0")


@dataclass(frozen=True)
class DesignModel:
    config: DesignConfig
    samples: lpv.LPVSamples
    tp: tp.TPModel
    fit: polyfit.PolynomialFit
    lfr: lfr_mod.LFR  # reduced, in (lambda, xi), of [A B; C D] (9 x 9)
    lfr_normalized: lfr_mod.LFR  # the same in delta in [-1, 1]^2
    summary: dict = field(repr=False)


def validation_points(config: DesignConfig) -> np.ndarray:
    """``n_random`` uniform random shapes (seeded) and the grid offset by half a step."""
    rng = np.random.default_rng(config.seed)
    random = np.column_stack(
        [
            rng.uniform(*SWEEP_RATIO_RANGE, config.n_random),
            rng.uniform(*SPAN_RATIO_RANGE, config.n_random),
        ]
    )
    lam = np.linspace(*SWEEP_RATIO_RANGE, config.n_sweep)
    xi = np.linspace(*SPAN_RATIO_RANGE, config.n_span)
    L, X = np.meshgrid(0.5 * (lam[1:] + lam[:-1]), 0.5 * (xi[1:] + xi[:-1]), indexing="ij")
    return np.vstack([random, np.column_stack([L.ravel(), X.ravel()])])


def _with_output_rows(S: np.ndarray) -> np.ndarray:
    """[A B] (..., 7, 9) -> [A B; C D] (..., 9, 9)."""
    CD = np.broadcast_to(np.hstack([C_OUTPUT, np.zeros((2, 2))]), (*S.shape[:-2], 2, 9))
    return np.concatenate([S, CD], axis=-2)


def _constant_entries(S: np.ndarray, tol: float) -> np.ndarray:
    """Samples with the entries that barely vary replaced by their mean."""
    span = S.max(axis=0) - S.min(axis=0)
    constant = span <= tol * np.abs(S).max()
    return np.where(constant, S.mean(axis=0), S), constant


def build_design_model(
    params: AircraftParameters,
    config: DesignConfig | None = None,
    cache_dir: str | Path | None = None,
) -> DesignModel:
    """LPV grid -> TP polytope and polynomial fit -> LFR, with the validation figures."""
    config = config or DesignConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    samples = lpv.sample_lpv(params, config.n_sweep, config.n_span, cache_dir)
    points = validation_points(config)
    reference, trimmed = lpv.sample_points(params, points, cache_dir)
    timings["sampling_s"] = time.perf_counter() - t0

    t = time.perf_counter()
    system = samples.system
    model = tp.tp_model(
        system, [samples.sweep_ratio, samples.span_ratio], keep=config.keep, hull=config.hull
    )
    tp_max, tp_mean = tp.tp_errors(model, points, reference)
    tp_max_trimmed, _ = tp.tp_errors(model, points[trimmed], reference[trimmed])
    timings["tp_s"] = time.perf_counter() - t

    t = time.perf_counter()
    L, X = np.meshgrid(samples.sweep_ratio, samples.span_ratio, indexing="ij")
    grid_points = np.column_stack([L.ravel(), X.ravel()])
    flat, constant = _constant_entries(system.reshape(-1, 7, 9), config.constant_tol)
    if config.per_entry_degrees:
        fit, entry_degrees = polyfit.fit_polynomial_per_entry(
            grid_points,
            _with_output_rows(flat),
            config.fit_degrees,
            bounds=BOUNDS,
            parameter_names=PARAMETER_NAMES,
        )
    else:
        fit = polyfit.fit_polynomial(
            grid_points,
            _with_output_rows(flat),
            config.fit_degrees,
            bounds=BOUNDS,
            parameter_names=PARAMETER_NAMES,
        )
        entry_degrees = np.zeros((9, 9, 2), int)
        entry_degrees[~np.all(flat == flat[0], axis=0)] = config.fit_degrees
    fit_err = polyfit.fit_errors(fit, points, _with_output_rows(reference))
    fit_max_trimmed = float(fit_err.per_sample[trimmed].max())
    naive = lfr_mod.lfr_from_polynomial(fit, "naive")
    horner = lfr_mod.lfr_from_polynomial(fit, "horner")
    reduced = lfr_mod.reduce_lfr(horner)
    normalized = lfr_mod.normalize_lfr(reduced, BOUNDS)
    fit_values = fit.evaluate(points)
    lfr_rel = _relative_errors(reduced.evaluate(points), fit_values)
    delta = (points - BOUNDS.mean(axis=1)) / (0.5 * np.ptp(BOUNDS, axis=1))
    normalized_rel = _relative_errors(normalized.evaluate(delta), fit_values)
    posed = well_posedness(reduced, BOUNDS)
    timings["lfr_s"] = time.perf_counter() - t

    t = time.perf_counter()
    vertex_checks = [controllability(S[:, :7], S[:, 7:]) for S in model.vertex_list()]
    grid_checks = [controllability(S[:, :7], S[:, 7:]) for S in system.reshape(-1, 7, 9)]
    timings["controllability_s"] = time.perf_counter() - t

    summary = {
        "grid": [config.n_sweep, config.n_span],
        "singular_values": {
            "lambda": model.singular_values[0].tolist(),
            "xi": model.singular_values[1].tolist(),
        },
        "vertices": int(np.prod(model.ranks)),
        "weights_per_parameter": list(model.ranks),
        "hull": config.hull,
        "tp_error_max": tp_max,
        "tp_error_mean": tp_mean,
        "tp_error_max_trimmed_points": tp_max_trimmed,
        "fit_degrees": list(config.fit_degrees),
        "fit_error_max": fit_err.max,
        "fit_error_mean": fit_err.mean,
        "fit_error_max_trimmed_points": fit_max_trimmed,
        "constant_entries": int(constant.sum()),
        "fit_entry_degrees": {
            _entry_name(i, j): entry_degrees[i, j].tolist()
            for i, j in zip(*np.nonzero(entry_degrees.sum(-1)), strict=True)
        },
        "lfr_sizes": dict(zip(PARAMETER_NAMES, reduced.block_sizes, strict=True)),
        "lfr_sizes_horner": dict(zip(PARAMETER_NAMES, horner.block_sizes, strict=True)),
        "lfr_sizes_naive": dict(zip(PARAMETER_NAMES, naive.block_sizes, strict=True)),
        "lfr_sizes_paper": {"lambda": 13, "xi": 10},
        "lfr_error_max": float(lfr_rel.max()),
        "lfr_normalized_error_max": float(normalized_rel.max()),
        "lfr_well_posed": bool(posed.well_posed),
        "lfr_det_constant": bool(posed.is_constant_det),
        "lfr_min_singular_value": float(posed.min_singular_value),
        "controllable": bool(all(c.controllable for c in vertex_checks + grid_checks)),
        "controllable_vertices": int(sum(c.controllable for c in vertex_checks)),
        "controllable_grid_points": int(sum(c.controllable for c in grid_checks)),
        "controllability_min_pbh_margin": float(min(c.pbh_margin for c in grid_checks)),
        "validation_points": len(points),
        "validation_points_elevator_saturated": int((~trimmed).sum()),
        "grid_trimmed_points": int(samples.trimmed.sum()),
        "grid_elevator_saturated_points": int((~samples.trimmed).sum()),
        "lpv_cache_key": samples.key,
        "timings": timings,
    }
    return DesignModel(config, samples, model, fit, reduced, normalized, summary)


def _entry_name(i: int, j: int) -> str:
    """Paper-style name of an entry of [A B; C D]: A12, B31, ... (1-based)."""
    return f"A{i + 1}{j + 1}" if j < 7 else f"B{i + 1}{j - 6}"


def _relative_errors(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    num = np.linalg.norm(values - reference, axis=(-2, -1))
    return num / np.linalg.norm(reference, axis=(-2, -1))


# Serialization ---------------------------------------------------------------------------------
def save_design_model(model: DesignModel, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``design_model.npz`` and ``design_model.json`` into ``out_dir``, atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = model.tp
    vertices = m.vertex_list()
    arrays = {
        "sweep_grid": m.grids[0],
        "span_grid": m.grids[1],
        "weights_lambda": m.weights[0],
        "weights_xi": m.weights[1],
        "vertex_A": vertices[:, :, :7],
        "vertex_B": vertices[:, :, 7:],
        "singular_values_lambda": m.singular_values[0],
        "singular_values_xi": m.singular_values[1],
        "sample_A": model.samples.A,
        "sample_B": model.samples.B,
        "sample_trimmed": model.samples.trimmed,
        "fit_monomials": model.fit.monomials,
        "fit_coefficients": model.fit.coefficients,
        "fit_center": model.fit.center,
        "fit_scale": model.fit.scale,
        "C": C_OUTPUT,
        "bounds": BOUNDS,
    }
    for prefix, lfr in (("lfr", model.lfr), ("lfr_normalized", model.lfr_normalized)):
        for name in ("M11", "M12", "M21", "M22"):
            arrays[f"{prefix}_{name}"] = getattr(lfr, name)
        arrays[f"{prefix}_block_sizes"] = np.array(lfr.block_sizes)
    npz, js = out / ARTEFACT, out / SUMMARY
    summary = {**model.summary, "config": asdict(model.config), "format_version": 1}
    atomic_write(npz, lambda f: np.savez_compressed(f, **arrays))
    atomic_write(js, json.dumps(summary, indent=2) + "\n")
    return npz, js


@value_equality
@dataclass(frozen=True)
class DesignArtefact:
    """The serialized design model, read back with numpy only (the FMUs use this)."""

    arrays: dict[str, np.ndarray]
    summary: dict

    @property
    def vertex_A(self) -> np.ndarray:
        return self.arrays["vertex_A"]

    @property
    def vertex_B(self) -> np.ndarray:
        return self.arrays["vertex_B"]

    def weights(self, sweep_ratio: float, span_ratio: float) -> np.ndarray:
        """Flat vertex weights at (lambda, xi): piecewise linear in each parameter, SN and NN."""
        # Per-parameter 1-D interpolation of each weight column (np.interp), not the bilinear
        # table interpolation of morphsim.util: the flat weights are the outer product.
        a = self.arrays
        w_l = [np.interp(sweep_ratio, a["sweep_grid"], col) for col in a["weights_lambda"].T]
        w_x = [np.interp(span_ratio, a["span_grid"], col) for col in a["weights_xi"].T]
        return np.outer(w_l, w_x).ravel()

    def system(self, sweep_ratio: float, span_ratio: float) -> tuple[np.ndarray, np.ndarray]:
        """TP-model (A, B) at (lambda, xi)."""
        w = self.weights(sweep_ratio, span_ratio)
        return np.tensordot(w, self.vertex_A, 1), np.tensordot(w, self.vertex_B, 1)


def load_design_model(path: str | Path) -> DesignArtefact:
    """Read ``design_model.npz`` (a file or the folder holding it) and its JSON summary."""
    path = Path(path)
    npz = path / ARTEFACT if path.is_dir() else path
    with np.load(npz) as data:
        arrays = {k: data[k] for k in data.files}
    js = npz.with_name(SUMMARY)
    summary = json.loads(js.read_text()) if js.exists() else {}
    return DesignArtefact(arrays, summary)
