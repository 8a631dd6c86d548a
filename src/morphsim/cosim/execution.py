"""The *execution*: the fixed-step run loop over a loaded system, its faults and its result.

:func:`simulate` runs a loaded :class:`~morphsim.cosim.system.System` once with a coupling
algorithm (:mod:`morphsim.cosim.algorithms`) and observers (:mod:`morphsim.cosim.observers`);
the FMUs stay loaded, and :meth:`~morphsim.cosim.system.System.reset` readies them for the
next run. :func:`run` loads, simulates once, frees and writes the results
(:mod:`morphsim.cosim.results`).

A failing FMU (an error status or an exception) stops the run; the error (with what the FMUs
logged at fmi2Discard or worse) and the last good time are recorded and the results up to it
are kept. An FMU that asks to end (fmi2Discard from fmi2DoStep with fmi2Terminated true) ends
the run normally, as FMI 2.0 means it: status ``"terminated"``, with the component and the time
it reached (fmi2LastSuccessfulTime), every sample up to it kept and a last one at that time.

Times are the FMUs' own: a stop time that is not a multiple of the step ends with a shorter
step, and the last sample is recorded at the stop time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from morphsim.cosim.algorithms import ALGORITHMS
from morphsim.cosim.observers import Observer, Recorder
from morphsim.cosim.results import RunResult, git_revision, write_results  # RunResult re-exported
from morphsim.cosim.system import CosimInputError, System, fmus_loaded, load

__all__ = ["DEFAULT_STEP_S", "RunResult", "fmus_loaded", "run", "simulate"]

#: The communication step (s) of a system whose SSD gives none and whose caller names none.
DEFAULT_STEP_S = 1e-3


def _check_algorithm(algorithm: str) -> None:
    if algorithm not in ALGORITHMS:
        raise CosimInputError(f"algorithm {algorithm!r} is not one of {sorted(ALGORITHMS)}")


def run(
    path: str | Path,
    stop_time: float | None = None,
    step: float | None = None,
    out: str | Path | None = None,
    algorithm: str = "gauss-seidel",
    observers: Sequence[Observer] | None = None,
) -> RunResult:
    """Load an SSP system, :func:`simulate` it once and free it.

    Parameters
    ----------
    path
        A ``.ssp`` archive or a folder (:func:`~morphsim.cosim.system.load`).
    stop_time, step, algorithm, observers
        As for :func:`simulate`.
    out
        When given, the CSV to write, with its metadata JSON beside it
        (:func:`~morphsim.cosim.results.write_results`).
    """
    wall = time.perf_counter()
    _check_algorithm(algorithm)
    system = load(path)
    try:
        result = simulate(system, stop_time, step, algorithm, observers)
    finally:
        system.close()
    result.wall_time_s = time.perf_counter() - wall
    if out is not None:
        write_results(result, out)
    return result


def _recorded(system: System, observers: list) -> bool | frozenset[str]:
    """What the exchange fetches for the recorders: every output (True), nothing beyond the
    connections (False), or the ``component.variable`` names they keep."""
    kept: set[str] = set()
    for observer in observers:
        if isinstance(observer, Recorder):
            wanted = observer.wanted(system)
            if wanted is None:
                return True
            kept |= wanted
    return frozenset(kept) if kept else False


def simulate(
    system: System,
    stop_time: float | None = None,
    step: float | None = None,
    algorithm: str = "gauss-seidel",
    observers: Sequence[Observer] | None = None,
) -> RunResult:
    """One run of a loaded system from its start time; the FMUs stay loaded.

    Parameters
    ----------
    system
        Freshly loaded or :meth:`~morphsim.cosim.system.System.reset`.
    stop_time
        The end (s); default the SSD's DefaultExperiment ``stopTime``.
    step
        The communication step (s); default the SSD's (the OSP fixed-step annotation that
        :func:`morphsim.cosim.ssp.write_ssp` writes), else :data:`DEFAULT_STEP_S`.
    algorithm
        ``"gauss-seidel"`` (:class:`~morphsim.cosim.algorithms.GaussSeidel`) or ``"jacobi"``
        (:class:`~morphsim.cosim.algorithms.Jacobi`).
    observers
        Called at every communication point; default one
        :class:`~morphsim.cosim.observers.Recorder`. The result's times and values are the
        first Recorder's (empty without one).

    Returns
    -------
    RunResult
        ``status`` ``"failed"`` if an FMU failed; the results up to the failure are kept.
    """
    wall = time.perf_counter()
    _check_algorithm(algorithm)
    t0 = system.start_time
    t_end = stop_time if stop_time is not None else system.stop_time
    if t_end is None or not math.isfinite(t_end) or t_end <= t0:
        raise CosimInputError(f"stop time {t_end!r} must be a finite time after the start {t0:g}")
    h = float(step) if step is not None else (system.step_size or DEFAULT_STEP_S)
    if not (math.isfinite(h) and h > 0):
        raise CosimInputError(f"communication step {step!r} s must be a finite number > 0")
    n = math.ceil((t_end - t0) / h - 1e-9)
    observers = [Recorder()] if observers is None else list(observers)
    # With a Recorder the exchange fetches the outputs it keeps (every one, by default), and
    # the Recorder copies them from it.
    coupling = ALGORITHMS[algorithm](system, record=_recorded(system, observers))
    for observer in observers:
        if isinstance(observer, Recorder):
            observer.start(system, n + 1, coupling.readings)
        else:
            observer.start(system, n + 1)
    status, error, last_good = "ok", None, t0
    end = None
    t = t0
    try:
        for s in system.slaves:
            s.fmu.setupExperiment(startTime=t0, stopTime=t_end)
            s.fmu.enterInitializationMode()
        coupling.exchange()
        for s in system.slaves:
            s.fmu.exitInitializationMode()
        for k in range(n + 1):
            coupling.exchange()
            for observer in observers:
                observer.observe(t)
            last_good = t
            if k == n:
                break
            dt = min(h, t_end - t)
            end = coupling.step(t, dt)
            if end is not None:
                status, last_good = "terminated", end.time
                if end.time > t:  # the FMU got part of the way: its outputs there, as fmpy does
                    for observer in observers:
                        observer.observe(end.time)
                break
            # t0 + (k+1) h, not a running sum: no drift; the last step ends at the stop time.
            t = t0 + (k + 1) * h if k + 1 < n else t + dt
    except Exception as exc:  # an FMU error status or an exception: stop, keep results
        status, error = "failed", f"at t = {t:g} s: {type(exc).__name__}: {exc}"
        logged = "; ".join(
            _named(s.name, s.logged_errors()) for s in system.slaves if s.logged_errors()
        )
        if logged:
            error += f" (logged: {logged})"
    metadata = {
        "system": system.name,
        "description": system.description,
        "source": system.source,
        "start_time": t0,
        "stop_time": t_end,
        "step": h,
        "algorithm": coupling.name,
        "fmu_guids": system.guids,
        "generation_tools": system.tools,
        "git_revision": git_revision(),
        "status": status,
        "error": error,
        "last_good_time": last_good,
    }
    if end is not None:
        metadata["terminated_by"], metadata["terminated_at"] = end.component, end.time
    recorder = next((o for o in observers if isinstance(o, Recorder)), None)
    wall_time_s = time.perf_counter() - wall
    if recorder is None:
        return RunResult(
            status, error, last_good, np.empty(0), [], np.empty((0, 0)), wall_time_s, metadata
        )
    k = recorder.count
    return RunResult(
        status,
        error,
        last_good,
        recorder.times[:k],
        recorder.columns,
        recorder.values[:k],
        wall_time_s,
        metadata,
        types=recorder.types,
        text_columns=recorder.text_columns,
        texts=recorder.texts[:k],
    )


def _named(name: str, text: str) -> str:
    """``text`` prefixed with the slave's name, unless the FMU already put it there."""
    return text if text.startswith(f"{name}: ") else f"{name}: {text}"
