"""The preview mode's plans: one per distinct commanded morph, made once and cached, and
carried in the controller FMUs' resources.

A preview controller starts from the nominal model's plan through the morph (the bound's
problem on the nominal plant, :mod:`morphsim.optimal.bound`, solved as ``morphsim bound``
solves it) and corrects it in flight. The plan depends on the schedule and the sample
period alone, so a scenario's variations (other plants, other gains) share it, and a sweep
over schedules plans each one once. :func:`nominal_plan` solves or reads it
(``$MORPHSIM_CACHE_DIR/bounds``, the bound cache); :func:`fmu_with_plans` writes a copy of
a controller FMU with plans added to its ``resources/plans``, named by
:func:`morphsim.preview.law.plan_key`, where the FMU looks for them.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import ComputationError
from morphsim.preview.law import HOLD_S, SETTLE_S, NominalPlan, plan_key

__all__ = [
    "fmu_with_plans",
    "nominal_plan",
    "preview_check",
    "preview_failures",
    "preview_fmus",
    "verify_preview",
]


def nominal_plan(
    schedule: MorphingSchedule,
    step_s: float,
    max_substep_s: float = 0.002,
    cache_dir: str | Path | None = None,
) -> tuple[NominalPlan, float]:
    """The nominal plan of ``schedule`` at communication steps of ``step_s`` (s), and the
    time it took (s; about 0 from the cache). Raises :class:`ComputationError` where the
    solve does not converge."""
    from morphsim.aircraft.parameters import load_parameters
    from morphsim.bounds import BoundJob, _cached_or_solved
    from morphsim.design.lpv import default_cache_dir
    from morphsim.optimal.bound import BoundProblem

    wall = time.perf_counter()
    end = schedule.start_s + schedule.duration_s + SETTLE_S
    problem = BoundProblem(load_parameters(), schedule, stop_time_s=end, step_s=step_s,
                           max_substep_s=max_substep_s, hold_s=HOLD_S,
                           settle_s=SETTLE_S)  # fmt: skip
    job = BoundJob(f"plan {plan_key(schedule, step_s)}", "nonlinear", problem)
    summary, arrays = _cached_or_solved(job, Path(cache_dir or default_cache_dir()) / "bounds")
    if not summary.converged:
        raise ComputationError(
            f"the nominal plan of {schedule} did not converge: {summary.error or summary.status}"
        )
    per = round(HOLD_S / step_s)
    x, u = np.asarray(arrays["x"]), np.asarray(arrays["u"])
    plan = NominalPlan(float(arrays["t"][0]), float(step_s), per, x[::per].copy(),
                       u[::per].copy(), schedule)  # fmt: skip
    return plan, time.perf_counter() - wall


def fmu_with_plans(fmu: str | Path, plans: Sequence[NominalPlan], out_dir: str | Path) -> Path:
    """A copy of the controller FMU ``fmu`` with ``plans`` in its resources/plans, in
    ``out_dir``; named by the FMU's and the plans' digest, so that it is written once."""
    fmu, out_dir = Path(fmu), Path(out_dir)
    keys = sorted({plan_key(p.schedule, p.step_s) for p in plans})
    h = hashlib.sha1(fmu.read_bytes())
    h.update(" ".join(keys).encode())
    path = out_dir / f"{fmu.stem}-preview-{h.hexdigest()[:12]}.fmu"
    if path.is_file():
        return path
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        staged = Path(tmp) / path.name
        shutil.copy2(fmu, staged)
        with zipfile.ZipFile(staged, "a", zipfile.ZIP_DEFLATED) as z:
            present = set(z.namelist())
            for plan in plans:
                name = f"resources/plans/{plan_key(plan.schedule, plan.step_s)}.npz"
                if name in present:
                    continue
                local = Path(tmp) / "plan.npz"
                plan.save(local)
                z.write(local, name)
                present.add(name)
        staged.replace(path)  # whole or not at all
    return path


def preview_fmus(
    laws, morphs, fmu_dir: str | Path, out_dir: str | Path, cache_dir=None
) -> tuple[dict[str, Path], float]:
    """Per law of ``laws`` (registry keys), a copy of its controller FMU in ``fmu_dir`` with the
    plans of every distinct morph of ``morphs`` (``(schedule, sample period (s), max sub-step
    (s))`` triples), in ``out_dir``; and the planning time (s)."""
    from morphsim.control.registry import LAWS

    plans: dict = {}
    wall = 0.0
    for schedule, period, substep in morphs:
        if (schedule, period) not in plans:
            plans[schedule, period], took = nominal_plan(schedule, period, substep, cache_dir)
            wall += took
    fmus = {
        law: fmu_with_plans(
            Path(fmu_dir) / f"{LAWS[law].fmu_model}.fmu", list(plans.values()), out_dir
        )
        for law in sorted(set(laws))
    }
    return fmus, wall


# The preview loop's check (morphsim design) ------------------------------------------------------
#: The design's settings the check follows: every 5th controller sample (10 ms).
PREVIEW_CHECK_STRIDE = 5


def _preview_chunk(args) -> dict:
    from morphsim.design.preview_loops import preview_loops

    params, plan, plants, stride, zeta = args
    checks = preview_loops(params, plan, plants, stride)
    return {name: c.summary(zeta, float("inf")) for name, c in checks.items()}


def verify_preview(
    params,
    schedule: MorphingSchedule,
    step_s: float,
    perturbations: dict,
    zeta: float,
    workers: int = 1,
    stride: int = PREVIEW_CHECK_STRIDE,
    progress=None,
) -> dict:
    """The preview mode's loop checked along its plans for each plant of ``perturbations``
    (:func:`morphsim.design.preview_loops.preview_loops`) of the aircraft ``params`` (the
    nominal plan is the bundled model's), with the gains the law designs along each plan,
    against the damping ``zeta``: per plant the counts, the failures (unstable where a gain
    could stabilize, stable below ``zeta``) and the plan's and the gains' figures; the
    nominal plan's time and the check's (s)."""
    from morphsim.design.flown import spawned_map

    say = progress or (lambda _msg: None)
    plan, plan_s = nominal_plan(schedule, step_s)
    say(f"preview check: nominal plan in {plan_s:.1f} s; {len(perturbations)} plants")
    wall = time.perf_counter()
    names = list(perturbations)
    chunks = [names[i :: max(1, workers)] for i in range(max(1, workers))]
    jobs = [(params, plan, {n: perturbations[n] for n in c}, stride, zeta)
            for c in chunks if c]  # fmt: skip
    parts = spawned_map(_preview_chunk, jobs, workers)
    merged = {k: v for part in parts for k, v in part.items()}
    plants = {n: merged[n] for n in names}
    return {
        "damping_required": zeta,
        "stride_samples": stride,
        "plan_key": plan_key(schedule, step_s),
        "plants": plants,
        "failures": preview_failures(plants, zeta),
        "plan_seconds": plan_s,
        "seconds": time.perf_counter() - wall,
    }


def preview_failures(plants: dict[str, dict], zeta: float) -> list[str]:
    """The preview check's failures: samples unstable where a gain scheduled on the shape
    could stabilize the loop, and stable samples damped below ``zeta``."""
    failures = []
    for name, s in plants.items():
        if s["unstable_avoidable"]:
            failures.append(
                f"preview loop, plant {name}: {s['unstable_avoidable']} of {s['points']} "
                f"samples unstable where the plant allows stability (max Re "
                f"{s['max_real_eig_outside_forced']:.4f} 1/s), at {s['unstable_avoidable_at']}"
            )
        if s["below_damping"]:
            failures.append(
                f"preview loop, plant {name}: {s['below_damping']} of {s['points']} samples "
                f"damped below {zeta} (least {s['min_damping_stable']:.3f}), at "
                f"{s['below_damping_at']}"
            )
    return failures


#: The preview check's file in a design folder, reused while its key holds.
PREVIEW_CHECK = "preview_check.json"


def _preview_code() -> str:
    """A digest of the source the preview check's figures follow: the preview core and the
    check itself (a cached check of other code is made again)."""
    from morphsim import preview
    from morphsim.design import preview_loops

    folder = Path(preview.__file__).parent
    h = hashlib.sha256()
    for path in (*sorted(folder.glob("*.py")), Path(preview_loops.__file__)):
        h.update(path.read_bytes())
    return h.hexdigest()[:20]


def preview_check(params, out_dir, design_key: str, zeta: float, workers: int = 1,
                  progress=None) -> dict:  # fmt: skip
    """:func:`verify_preview` for the case-2 plants along the paper's morph at 2 ms, read from
    ``out_dir/preview_check.json`` where made for the same design (``design_key``), plan,
    code and settings, else checked and written there."""
    import json

    from morphsim.aircraft.dynamics import PAPER_CASE2
    from morphsim.util import atomic_write

    schedule, step_s = MorphingSchedule(), 0.002
    text = repr((design_key, plan_key(schedule, step_s), PREVIEW_CHECK_STRIDE, zeta,
                 sorted(PAPER_CASE2), _preview_code()))  # fmt: skip
    check_key = hashlib.sha256(text.encode()).hexdigest()[:20]
    path = Path(out_dir) / PREVIEW_CHECK
    try:
        saved = json.loads(path.read_text())
        if saved.get("key") == check_key:
            return saved
    except (OSError, ValueError):
        pass  # missing or damaged: checked again
    check = verify_preview(params, schedule, step_s, PAPER_CASE2, zeta, workers,
                           progress=progress)  # fmt: skip
    check["key"] = check_key
    atomic_write(path, json.dumps(check, default=float))
    return check
