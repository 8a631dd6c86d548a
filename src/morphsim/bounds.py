"""The bound of every run of a scenario: the problems, the solves, the replay, the cache.

One run per variation (the bound depends on the plant and the morph, not on the law). For the
nonlinear plant (:mod:`morphsim.optimal.bound`) each run is solved

1. from each starting guess (:func:`~morphsim.optimal.bound.guesses`) on a coarse plant (10 ms
   RK4 steps, the same 0.1 s inputs; at most 300 iterations): a screen of the basins, about
   5x cheaper an iteration;
2. on the FMU's plant from the best screened solution, warm-started with its multipliers
   (then from the other, then from the guesses themselves, where one does not converge):
   the bound, polished where the constraint tolerance was coarse against it;
3. flown in closed loop on the FMU's stepper (:func:`~morphsim.optimal.tracking.replay`).

Each guess's screened ``s`` and the final one are reported. Two full solves on the FMU's
plant per run were measured at 2x the time (about 1 s an iteration, 50 to 280 iterations
each), and a warm start from a neighbouring plant's solution took more iterations than a
cold start, so neither is used.

For the LPV plant (:mod:`morphsim.optimal.lpv_bound`) the same problem is a linear program,
whose optimum is global; beside it comes the certificate, the LP over any input at every
communication step from the run's start, a lower bound for every controller.

Each solved run is cached under a key of the plant, its data, the schedule, the problem, the
solver's settings and the code, so a repeat takes seconds.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, astuple, dataclass, field, replace
from pathlib import Path

import numpy as np

from morphsim.errors import ComputationError, InputError
from morphsim.optimal.bound import (
    BoundProblem,
    Tolerances,
    coarse,
    guesses,
    input_limits,
    solve_bound,
)
from morphsim.util import atomic_write

__all__ = ["TARGET_METRICS", "BoundJob", "RunBound", "bound_jobs", "bound_scenario", "solve_job"]

#: The tolerances of ``morphsim bound`` (:class:`~morphsim.optimal.bound.Tolerances`).
DEFAULT_TOLERANCES = Tolerances()
#: Stage 1: the guesses screened on a plant of this step (s), at these tolerances.
SCREEN_STEP_S = 0.01
SCREEN_TOLERANCES = Tolerances(optimality=1e-8, constraint=1e-7, relative=1e-4, max_iter=300)
_FORMAT = 1  # bump when the cached arrays change meaning


@dataclass(frozen=True)
class BoundJob:
    """One run to bound: its name, the plant (``"nonlinear"`` or ``"lpv"``, with the LPV
    plant's data, perturbed) and the problem."""

    name: str
    plant: str
    problem: BoundProblem
    lpv: object | None = None  # LPVPlantData, perturbed (lpv plant only)
    tolerances: Tolerances = field(default_factory=Tolerances)
    #: LPV plant: ``(name, ((metric, value), ...))`` tuples to certify (:func:`bound_scenario`)
    targets: tuple = ()


@dataclass(frozen=True)
class RunBound:
    """What a run's bound is, as ``morphsim bound --json`` prints it (SI units)."""

    name: str
    plant: str
    bound: float | None
    converged: bool
    status: str
    replay_ratio: float | None
    replay_max_abs_dV_mps: float | None
    replay_max_abs_dH_m: float | None
    guesses: dict[str, float | None]
    guess: str
    iterations: int
    solve_time_s: float
    certificate: float | None = None  # LPV: the lower bound for any controller
    #: LPV: per target, the smallest scale of it any input reaches (> 1: the target is
    #: impossible on this plant)
    certificates: dict[str, float | None] = field(default_factory=dict)
    cached: bool = False
    error: str | None = None

    def record(self) -> dict:
        return asdict(self)


def _code_digest() -> str:
    """The source of the model, the steppers and these solvers."""
    from morphsim import numerics
    from morphsim.aircraft import (
        aerodynamics,
        atmosphere,
        differentiation,
        dynamics,
        lpv_plant,
        parameters,
        stepper,
        trim,
    )
    from morphsim.control import schedule
    from morphsim.optimal import bound, lpv_bound, symbolic, tracking, transcription

    h = hashlib.sha256(f"format{_FORMAT}".encode())
    modules = (aerodynamics, atmosphere, differentiation, dynamics, lpv_plant, parameters,
               stepper, trim, schedule, numerics, bound, lpv_bound, symbolic, tracking,
               transcription)  # fmt: skip
    for path in (*(m.__file__ for m in modules), __file__):
        h.update(Path(path).read_bytes())
    return h.hexdigest()


def job_key(job: BoundJob) -> str:
    """The cache key of ``job``: plant, data, schedule, problem, tolerances and code."""
    import casadi

    p = job.problem
    described = {
        "plant": job.plant,
        "params": {k: v for k, v in p.params.to_dict().items() if k != "provenance"},
        "schedule": repr(p.schedule),
        "perturbation": asdict(p.perturbation),
        "problem": {k: getattr(p, k) for k in ("stop_time_s", "step_s", "max_substep_s",
                                               "hold_s", "settle_s", "V_ref_mps", "h_ref_m")},
        "tolerances": asdict(job.tolerances),
        "screen": [SCREEN_STEP_S, asdict(SCREEN_TOLERANCES)],
        "targets": job.targets,
        "casadi": casadi.__version__,
    }  # fmt: skip
    h = hashlib.sha256(json.dumps(described, sort_keys=True, default=str).encode())
    h.update(_code_digest().encode())
    if job.lpv is not None:
        for name, a in sorted(job.lpv.arrays().items()):
            h.update(name.encode() + np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


def _arrays(t, u, x, s: float | None, status: str) -> dict[str, np.ndarray]:
    """A run's ``DIR/<variation>.npz``: ``t``, ``u``, ``x``, ``s`` (NaN: none) and ``status``."""
    return {"t": t, "u": u, "x": x, "s": np.array(np.nan if s is None else s),
            "status": np.array(status)}  # fmt: skip


def _failed(name: str, plant: str, e: BaseException) -> tuple[RunBound, dict]:
    """A run that raised: its error, no bound and no arrays."""
    return RunBound(name, plant, None, False, "error", None, None, None, {}, "", 0, 0.0,
                    error=_one_line(e)), {}  # fmt: skip


def _replay_nonlinear(problem: BoundProblem, result):
    from morphsim.aircraft.stepper import AircraftStepper
    from morphsim.optimal.tracking import replay, tv_lqr
    from morphsim.optimal.transcription import plant_terms, step_jacobians

    n = len(result.u)
    W, dt, sub = plant_terms(problem.params, problem.schedule, result.t[0], problem.step_s, n,
                             problem.perturbation, problem.max_substep_s)  # fmt: skip
    Phi, Gamma = step_jacobians(dt, sub, result.x[:-1], result.u, W)
    gains = tv_lqr(Phi, Gamma)
    _, last = problem.ends()
    stepper = AircraftStepper(problem.params, result.x[0], problem.perturbation,
                              problem.max_substep_s)  # fmt: skip
    low, high = input_limits(problem.params)
    return replay(stepper, problem.schedule, result.t, result.x, result.u, gains, low, high,
                  (last.elevator_rad, last.throttle_pct), problem.stop_time_s,
                  problem.V_ref_mps, problem.h_ref_m)  # fmt: skip


def _solve_nonlinear(job: BoundJob) -> tuple[RunBound, dict]:
    problem, tol = job.problem, job.tolerances
    wall = time.perf_counter()
    screen_tol = replace(SCREEN_TOLERANCES, max_iter=min(SCREEN_TOLERANCES.max_iter, tol.max_iter))
    found, screened, iterations = {}, [], 0
    for start in guesses(problem):  # stage 1: each guess on the coarse plant
        r = solve_bound(coarse(problem, SCREEN_STEP_S), start, screen_tol)
        iterations += r.iterations
        found[f"{start.name} (10 ms screen)"] = r.s
        if r.converged:
            screened.append(r)
    screened.sort(key=lambda r: r.s)
    # stage 2: the FMU's plant from the best screened solution (its multipliers too), then
    # from the others, then from the guesses themselves
    starts = [replace(r.nodes, s=max(r.s, 1e-9)) for r in screened] + guesses(problem)
    result = None
    for start in starts:
        result = solve_bound(problem, start, tol)
        iterations += result.iterations
        if result.converged:
            break
    found[f"{result.guess} (the FMU's plant)"] = result.s
    if result.converged and tol.constraint > tol.relative * result.s:
        # solved at a violation too coarse for this s: polished from itself, scaled to it
        polished = solve_bound(problem, replace(result.nodes, s=result.s), tol)
        iterations += polished.iterations
        if polished.converged:
            result = polished
    ratio = dV = dH = None
    if result.converged:
        flown = _replay_nonlinear(problem, result)
        dV, dH = float(flown.max_abs_dV_mps), float(flown.max_abs_dH_m)
        ratio = flown.worst / result.s if result.s > 0 else None
    summary = RunBound(job.name, job.plant, result.s, result.converged, result.status, ratio,
                       dV, dH, found, result.guess, iterations,
                       time.perf_counter() - wall)  # fmt: skip
    return summary, _arrays(result.t, result.u, result.x, result.s, result.status)


#: The metrics a certificate target may bound: the state (index) and its unit in SI.
TARGET_METRICS = {
    "max_abs_dV_mps": (0, 1.0),
    "max_abs_dH_m": (4, 1.0),
    "max_abs_dalpha_deg": (1, math.pi / 180.0),
    "max_abs_dq_degps": (2, math.pi / 180.0),
}


def _target_limits(job: BoundJob, times: np.ndarray, values: dict[str, float]) -> list:
    """``solve_lp`` limits for a target: each metric's state, its reference (V_ref, h_ref,
    the scheduled trim's alpha as the metrics read it, q = 0) and the target as weight."""
    p, data = job.problem, job.lpv
    alpha_trim = np.array([data.point(m.sweep_ratio, m.span_ratio).x_trim[1]
                           for m in map(p.schedule, times)])  # fmt: skip
    refs = {0: p.V_ref_mps, 4: p.h_ref_m, 1: alpha_trim, 2: 0.0}
    out = []
    for metric, value in values.items():  # names checked by bound_jobs
        i, unit = TARGET_METRICS[metric]
        out.append((i, refs[i], float(value) * unit))
    return out


def _solve_lpv(job: BoundJob) -> tuple[RunBound, dict]:
    from morphsim.aircraft.lpv_plant import LPVStepper
    from morphsim.optimal.lpv_bound import affine_steps, solve_lp
    from morphsim.optimal.tracking import replay, tv_lqr

    problem, data = job.problem, job.lpv
    wall = time.perf_counter()
    sched = problem.schedule
    x_start, _ = data.point(*sched.start).equilibrium()
    x_end, u_end = data.point(*sched.end).equilibrium()
    n_run = round(problem.stop_time_s / problem.step_s)
    steps = affine_steps(data, sched, 0.0, problem.step_s, n_run, problem.max_substep_s)
    t0, _ = problem.window()
    K, per = problem.intervals()
    k0 = round(t0 / problem.step_s)
    span = slice(k0, k0 + K * per)
    window = replace(steps, t0_s=t0, c=steps.c[span], Phi=steps.Phi[span], Gamma=steps.Gamma[span])
    low, high = input_limits(problem.params)
    deviations = [(0, problem.V_ref_mps, 1.0), (4, problem.h_ref_m, 1.0)]
    pinned = solve_lp(window, x_start, low, high, deviations, per=per, x_end=x_end)
    free = solve_lp(steps, x_start, low, high, deviations)
    run_times = problem.step_s * np.arange(n_run + 1)
    certificates = {}
    for name, values in job.targets:
        limits = _target_limits(job, run_times, dict(values))
        r = solve_lp(steps, x_start, low, high, limits)
        certificates[name] = r.dual_s if r.converged else None
    times = t0 + problem.step_s * np.arange(K * per + 1)
    ratio = dV = dH = None
    if pinned.converged:
        gains = tv_lqr(window.Phi, window.Gamma)
        stepper = LPVStepper(data, pinned.x[0], problem.max_substep_s)
        flown = replay(stepper, sched, times, pinned.x, pinned.u, gains, low, high, u_end,
                       problem.stop_time_s, problem.V_ref_mps, problem.h_ref_m)  # fmt: skip
        dV, dH = float(flown.max_abs_dV_mps), float(flown.max_abs_dH_m)
        ratio = flown.worst / pinned.s if pinned.s > 0 else None
    summary = RunBound(job.name, job.plant, pinned.s, pinned.converged, pinned.status, ratio,
                       dV, dH, {"lp": pinned.s}, "lp", pinned.iterations + free.iterations,
                       time.perf_counter() - wall,
                       certificate=free.dual_s if free.converged else None,
                       certificates=certificates)  # fmt: skip
    return summary, _arrays(times, pinned.u, pinned.x, pinned.s, pinned.status)


def solve_job(job: BoundJob) -> tuple[RunBound, dict]:
    """Solve one run (module docstring); an error is the run's, named in its summary."""
    try:
        return (_solve_lpv if job.plant == "lpv" else _solve_nonlinear)(job)
    except (InputError, ComputationError, RuntimeError, ValueError) as e:
        return _failed(job.name, job.plant, e)


def _one_line(e: BaseException) -> str:
    """``e`` as one line: its type and the lines of its message that say something (a CasADi
    error's first lines only give where it was raised)."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    said = [line for line in lines if not line.startswith(("Error in", ".../"))] or lines
    return f"{type(e).__name__}: {'; '.join(said)[:400]}"


def _cached(path: Path) -> tuple[RunBound, dict] | None:
    try:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files if k != "summary"}
            summary = RunBound(**json.loads(str(npz["summary"])))
    except (OSError, ValueError, KeyError, TypeError):
        return None  # missing or damaged: solved again
    return replace(summary, cached=True), arrays


def _cached_or_solved(job: BoundJob, cache_dir: Path) -> tuple[RunBound, dict]:
    path = cache_dir / f"bound-{job_key(job)}.npz"
    hit = _cached(path)
    if hit is not None:
        return replace(hit[0], name=job.name), hit[1]
    summary, arrays = solve_job(job)
    if summary.error is None:  # a failure is not remembered: the next run tries again
        record = json.dumps(summary.record())
        atomic_write(path, lambda f: np.savez(f, summary=np.array(record), **arrays))
    return summary, arrays


def _worker_init() -> None:
    # One thread per process: the runs share the cores, not one run's linear algebra.
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")


def bound_jobs(
    scenario,
    fmu_dir: str | Path | None = None,
    params=None,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
    targets: dict[str, dict[str, float]] | None = None,
) -> list[BoundJob]:
    """One job per variation of ``scenario`` on its plant: the schedule, the perturbation
    (any of delta_CL, delta_CD, delta_CM, delta_Q, delta_mass), the stop time and the
    communication step of the scenario, and the aircraft's ``max_substep_s``."""
    from morphsim.aircraft.parameters import load_parameters

    params = params or load_parameters()
    commanded = [r.name for r in scenario.runs() if "reference" in r.parameters]
    if commanded:  # the limit is of holding the operating point through the morph
        raise InputError(
            f"scenario {scenario.name}: {len(commanded)} runs ({', '.join(commanded[:3])}"
            f"{', ...' if len(commanded) > 3 else ''}) command a reference; the "
            "physical limit is that of holding the operating point through the morph, so a "
            "commanded run has none (bound the scenario without its [system.reference])"
        )
    for name, values in (targets or {}).items():
        for metric, value in values.items():
            if metric not in TARGET_METRICS:
                raise InputError(
                    f"target {name!r}: metric {metric!r} is not one of {sorted(TARGET_METRICS)}"
                )
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"target {name!r}: {metric} = {value!r} must be a number > 0")
    lpv = None
    if scenario.plant == "lpv":
        from morphsim.fmu_resources import lpv_plant_of

        fmu = Path(fmu_dir or "results/fmus") / f"{scenario.aircraft_fmu}.fmu"
        if not fmu.is_file():
            raise InputError(f"{fmu} not found: the LPV plant's bound reads the LPV FMU's data")
        source = str(scenario.aircraft.get("lpv_source", "samples"))
        lpv = lpv_plant_of(fmu, source)
    jobs, seen = [], set()
    for run in scenario.runs():
        if run.variation in seen:
            continue
        seen.add(run.variation)
        a = run.parameters["aircraft"]
        problem = BoundProblem(
            params,
            run.schedule(),
            run.perturbation(),
            stop_time_s=scenario.stop_time_s,
            step_s=scenario.step_s,
            max_substep_s=float(a.get("max_substep_s", 0.002)),
        )
        problem.window()  # a window that is empty is the scenario's error, named now
        problem.intervals()
        data = lpv.perturbed(problem.perturbation) if lpv is not None else None
        frozen = tuple((k, tuple(sorted(v.items()))) for k, v in (targets or {}).items())
        jobs.append(BoundJob(run.variation, scenario.plant, problem, data, tolerances,
                             frozen if data is not None else ()))  # fmt: skip
    return jobs


def bound_scenario(
    scenario,
    out: str | Path | None = None,
    workers: int = 1,
    fmu_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
    progress: Callable[[RunBound], None] | None = None,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
    targets: dict[str, dict[str, float]] | None = None,
) -> dict:
    """Bound every variation of ``scenario`` over ``workers`` processes; write
    ``out/<variation>.npz`` (t, u, x, s, status) and ``out/bounds.json``. One run's failure
    is its own: the others are kept. Returns ``{"runs": [...], "wall_time_s": ...}``.

    ``targets`` (LPV plant only): name -> {metric: value} of :data:`TARGET_METRICS` (e.g. a
    published run's max |dV|, |dH|, |dalpha| and |dq|); each run's ``certificates[name]`` is
    the smallest t for which some input keeps every metric within t times its value, over
    the whole run with any input at every step: above 1, no controller reaches the target."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    from morphsim.design.lpv import default_cache_dir

    wall = time.perf_counter()
    jobs = bound_jobs(scenario, fmu_dir, tolerances=tolerances, targets=targets)
    cache = Path(cache_dir or default_cache_dir()) / "bounds"
    results: dict[str, tuple[RunBound, dict]] = {}
    if workers > 1 and len(jobs) > 1:
        _worker_init()  # spawned children inherit the environment
        with ProcessPoolExecutor(min(workers, len(jobs)), get_context("spawn"),
                                 initializer=_worker_init) as pool:  # fmt: skip
            # the largest perturbations first: they take the most iterations, and a long run
            # started last would leave a core idle
            order = sorted(jobs, key=lambda j: -sum(map(abs, astuple(j.problem.perturbation))))
            futures = {pool.submit(_cached_or_solved, j, cache): j.name for j in order}
            for future in as_completed(futures):
                name = futures[future]
                results[name] = _collect(name, future, scenario.plant)
                if progress:
                    progress(results[name][0])
    else:
        for j in jobs:
            results[j.name] = _cached_or_solved(j, cache)
            if progress:
                progress(results[j.name][0])
    runs = [results[j.name][0] for j in jobs]
    if out is not None:
        out = Path(out)
        for j in jobs:
            arrays = results[j.name][1]
            if arrays:
                atomic_write(out / f"{j.name}.npz", lambda f, a=arrays: np.savez(f, **a))
    summary = {
        "scenario": scenario.name,
        "plant": scenario.plant,
        "runs": [r.record() for r in runs],
        "wall_time_s": time.perf_counter() - wall,
    }
    if out is not None:
        atomic_write(Path(out) / "bounds.json", json.dumps(summary, indent=2))
    return summary


def _collect(name: str, future, plant: str) -> tuple[RunBound, dict]:
    try:
        return future.result()
    except Exception as e:  # a worker that died: this run's failure, not the others'
        return _failed(name, plant, e)
