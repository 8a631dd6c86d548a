"""What runs inside a sweep worker process: one sample on FMUs loaded once per process.

The FMUs travel with the tasks as bytes (a cluster's workers need not share our disk): the
first task in a process writes them to a private folder, builds one SSP system per controller
and loads it; later tasks only :meth:`~morphsim.cosim.system.System.reset` the loaded system
(fmi2Reset and the sample's parameters) and simulate. A task never raises: every failure is a
``failed`` record with its error, and a system that failed to reset is loaded afresh.

The workers of :func:`morphsim.sweep.runner.local_cluster` carry :class:`QuietClose`, which lets
a heartbeat still waiting for the scheduler's reply finish before the worker closes.
"""

from __future__ import annotations

import asyncio
import atexit
import os
import shutil
import tempfile
import threading
import time
import traceback
from pathlib import Path

from distributed import WorkerPlugin

__all__ = ["CRASH_ENV", "QuietClose", "ignore_interrupts", "run_chunk", "run_sample"]

#: Fault injection for the tests: a worker process that picks up the sample with this id dies
#: on the spot (os._exit), as a crashed worker would.
CRASH_ENV = "MORPHSIM_SWEEP_CRASH_SAMPLE"

_state: dict = {}  # digest -> {"dir": Path, "systems": {controller: System}, "data": {...}}
# One run at a time per process: the loaded systems are shared, and pythonfmu serializes on the
# GIL anyway, so a worker with several threads gains nothing and must not interleave runs.
_lock = threading.Lock()


def _leave_quietly() -> None:
    # pythonfmu's prebuilt binary corrupts the heap in its exit-time teardown (docs/fmus.md), so
    # skip the teardown (exit_now), but remove the FMU folders first; results are sent by now.
    from morphsim.util import exit_now

    for state in _state.values():
        for system in state["systems"].values():
            shutil.rmtree(system.workdir, ignore_errors=True)
        shutil.rmtree(state["dir"], ignore_errors=True)
    exit_now(0)


class QuietClose(WorkerPlugin):
    """Stop the worker's heartbeats and let the one in flight finish before the worker closes.

    ``Worker.close`` stops the heartbeat's periodic callback late and then closes its
    connections, the one a heartbeat may still be waiting on for the scheduler's reply among
    them: that heartbeat then fails and logs "Failed to communicate with scheduler during
    heartbeat" with a traceback, at the end of every sweep whose close meets a heartbeat in
    flight (a heartbeat every 0.5 s, a reply that takes tens of ms on a loaded machine). A
    plugin's teardown runs inside ``Worker.close`` before those connections close.
    """

    name = "morphsim-quiet-close"
    #: The longest wait for a heartbeat's reply, s: a scheduler that has not replied by then is
    #: gone, and the worker closes anyway (well within the nanny's 4 s to close it).
    wait_s = 2.0

    async def teardown(self, worker) -> None:
        worker.periodic_callbacks["heartbeat"].stop()
        # A heartbeat in flight holds a connection to the scheduler from the worker's pool.
        address, deadline = worker.scheduler.addr, time.monotonic() + self.wait_s
        while worker.rpc.occupied.get(address) and time.monotonic() < deadline:
            await asyncio.sleep(0.01)


def ignore_interrupts() -> None:
    """Let Ctrl-C reach only the client: a worker of a local cluster shares its terminal."""
    import signal

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _prepared(blobs: dict[str, bytes], digest: str) -> dict:
    state = _state.get(digest)
    if state is None:
        for old in _state.values():
            for system in old["systems"].values():
                system.close()
            shutil.rmtree(old["dir"], ignore_errors=True)
        _state.clear()
        folder = Path(tempfile.mkdtemp(prefix="morphsim_sweep_"))
        for name, data in blobs.items():
            (folder / name).write_bytes(data)
        state = _state[digest] = {"dir": folder, "systems": {}, "data": {}}
        atexit.register(_leave_quietly)
    return state


def _commanded(parameters: dict) -> tuple[str, ...]:
    """The channels a sample's parameters command (the ReferenceCommand FMU's kinds set)."""
    from morphsim.control.reference import CHANNELS, parameter_names

    ref = parameters.get("reference", {})
    return tuple(c for c in CHANNELS if parameter_names(c)["kind"][0] in ref)


def _system(state: dict, controller: str, plant: str = "nonlinear", commanded: tuple = ()):
    """The loaded system of ``controller`` on ``plant``, with the ReferenceCommand FMU driving
    the ``commanded`` channels (one system per combination, reset between samples)."""
    from morphsim.cosim.ssp import Component, write_ssp
    from morphsim.cosim.system import load
    from morphsim.scenario import CONTROLLER_FMUS, PLANT_FMUS, connections

    key = (controller, commanded)
    system = state["systems"].get(key)
    if system is None:
        folder = state["dir"]
        comps = [
            Component("schedule", folder / "MorphingSchedule.fmu"),
            Component("aircraft", folder / f"{PLANT_FMUS[plant]}.fmu"),
            Component("controller", folder / f"{CONTROLLER_FMUS[controller]}.fmu"),
        ]
        if commanded:
            comps.append(Component("reference", folder / "ReferenceCommand.fmu"))
        name = "_".join((controller, *commanded))
        ssp = write_ssp(folder / f"{name}.ssp", f"sweep_{name}", comps,
                        connections(commanded=commanded), 0.0, 40.0)  # fmt: skip
        system = state["systems"][key] = load(ssp)
    return system


def _design(state: dict, controller: str):
    from morphsim.fmu_resources import design_of
    from morphsim.scenario import CONTROLLER_FMUS

    if controller not in state["data"]:
        fmu = state["dir"] / f"{CONTROLLER_FMUS[controller]}.fmu"
        state["data"][controller] = design_of(fmu)
    return state["data"][controller]


def run_sample(
    sample: dict,
    parameters: dict,
    blobs: dict[str, bytes],
    digest: str,
    stop_time_s: float,
    step_s: float,
    plant: str = "nonlinear",
) -> dict:
    """Run one sample on ``plant`` (a key of :data:`morphsim.scenario.PLANT_FMUS`, whose FMU
    ``blobs`` hold); returns ``{"status", "error", "metrics", "wall_time_s", "worker"}``."""
    if os.environ.get(CRASH_ENV) == sample["id"]:
        os._exit(3)
    with _lock:
        return _run_one(sample, parameters, blobs, digest, stop_time_s, step_s, plant)


def _run_one(sample, parameters, blobs, digest, stop_time_s, step_s, plant="nonlinear") -> dict:
    """:func:`run_sample`'s body, the lock held by the caller."""
    import time

    from morphsim.analysis.metrics import departure, unsettled_commands
    from morphsim.cosim.execution import simulate
    from morphsim.cosim.observers import Recorder
    from morphsim.runner import MEASURED_COLUMNS, measure
    from morphsim.scenario import Run, fmu_parameters

    wall = time.perf_counter()
    record = {"status": "failed", "error": None, "metrics": None, "worker": os.getpid()}
    controller = sample["controller"]
    try:
        state = _prepared(blobs, digest)
        commanded = _commanded(parameters)
        system = _system(state, controller, plant, commanded)
        values = fmu_parameters(parameters)
        try:
            system.reset(values)
        except Exception:
            # A system left broken by an earlier run: load it again once.
            system.close()
            state["systems"].pop((controller, commanded), None)
            system = _system(state, controller, plant, commanded)
            system.reset(values)
        # Only the columns the metrics read: the outputs nothing reads are not computed.
        result = simulate(system, stop_time_s, step_s, observers=[Recorder(MEASURED_COLUMNS)])
        record.update(status=result.status, error=result.error)
        if result.status == "ok":
            run = Run(sample["id"], controller, sample["id"], parameters)
            record["metrics"] = measure(result, run, _design(state, controller))
            departed = departure(record["metrics"]) or unsettled_commands(record["metrics"])
            if departed:
                record.update(status="failed", error=departed)
    except Exception as exc:  # a metric that cannot be measured fails the run too
        record.update(
            status="failed",
            error=f"{type(exc).__name__}: {exc}",
            metrics=None,
            traceback=traceback.format_exc(limit=5),
        )
    record["wall_time_s"] = time.perf_counter() - wall
    return record


def _lpv_plant(state: dict):
    from morphsim.fmu_resources import lpv_plant_of
    from morphsim.scenario import PLANT_FMUS

    if "lpv" not in state["data"]:
        state["data"]["lpv"] = lpv_plant_of(state["dir"] / f"{PLANT_FMUS['lpv']}.fmu")
    return state["data"]["lpv"]


def run_chunk(
    controller: str,
    samples: list[dict],
    parameters: list[dict],
    blobs: dict[str, bytes],
    digest: str,
    stop_time_s: float,
    step_s: float,
    plant: str = "nonlinear",
) -> list[dict]:
    """Run samples of one controller on ``plant`` as lanes of the batch engine
    (:func:`morphsim.sweep.batch.run_chunk`) with the design its controller FMU carries (and
    the LPV plant the LPV FMU carries); one record per sample, as :func:`run_sample` returns.
    Never raises: a chunk that cannot run at all is a failed record per sample."""
    import time

    from morphsim.sweep import batch

    with _lock:
        wall = time.perf_counter()
        try:
            state = _prepared(blobs, digest)
            data = _design(state, controller)
            lpv = _lpv_plant(state) if plant == "lpv" else None

            def fallback(sample: dict, params: dict) -> dict:
                return _run_one(sample, params, blobs, digest, stop_time_s, step_s, plant)

            return batch.run_chunk(
                controller, samples, parameters, data, stop_time_s, step_s, fallback, lpv
            )
        except Exception as exc:
            share = (time.perf_counter() - wall) / max(len(samples), 1)
            return [
                {
                    "status": "failed",
                    "error": f"{type(exc).__name__}: {exc}",
                    "metrics": None,
                    "worker": os.getpid(),
                    "wall_time_s": share,
                    "traceback": traceback.format_exc(limit=5),
                }
                for _ in samples
            ]
