"""Run a sweep on Dask, streaming one row per finished run into a resumable CSV table.

By default a :class:`distributed.LocalCluster` of worker processes (one per core, one thread
each: pythonfmu FMUs serialize on the GIL); ``scheduler="tls://host:port"`` (or ``tcp://``)
uses an existing cluster instead, over TLS with the files of
:func:`morphsim.sweep.security.cluster_security`. The FMUs are scattered to every worker once
as bytes; each worker process loads them once and resets them between runs
(:mod:`morphsim.sweep.worker`).

The table ``results.csv`` gets one line per finished run, written in one call and flushed, so
that an interrupted sweep (Ctrl-C, a crash) leaves every completed row readable; a trailing
partial line is dropped when the table is read again. Rerunning the same sweep into the same
folder skips the samples already in the table.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import re
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from morphsim.analysis.metrics import METRIC_KEYS
from morphsim.errors import ComputationError, InputError
from morphsim.scenario import CONTROLLER_FMUS
from morphsim.sweep.spec import SweepError, SweepSpec
from morphsim.sweep.table import (  # re-exported: the table's names where they were
    COLUMNS,
    DIAGNOSTICS,
    WORKER_ERROR,
    _appended,
    _lost_to_a_worker,
    _repair,
    _row,
    read_table,
)
from morphsim.util import atomic_write

__all__ = [
    "COLUMNS",
    "CONDITIONING_FACTOR",
    "DIAGNOSTICS",
    "ENGINES",
    "NUDGE_MPS",
    "VALIDATION_TOLERANCE",
    "WORKER_ERROR",
    "local_cluster",
    "read_table",
    "run_sweep",
    "same_error",
]

#: How a sweep runs its samples: through the FMU co-simulation, or as vectorized lanes of the
#: same kernels (:mod:`morphsim.sweep.batch`), validated against the FMUs on a random subset.
ENGINES = ("fmu", "batch")
#: The batch engine's agreement with the FMU engine, per metric: ``|batch - fmu| <= rtol *
#: |fmu| + atol``. Both take the same steps with the same kernels and the same unit
#: conversions; they differ by the rounding of numpy's elementwise functions against math's
#: (1e-16 relative per operation). Measured (bench/sweep_engines.py, 24 robustness runs of 40 s):
#: 1e-13 relative on runs that never saturate, up to 2.6e-7 on runs with bang-bang saturation
#: episodes, where a sample lands on the other side of a limit. rtol 1e-6 leaves a factor 4
#: over that; atol covers metrics that are zero up to rounding (a settled deviation of 1e-13 m).
VALIDATION_TOLERANCE = {"rtol": 1e-6, "atol": 1e-9}
#: Not every run is well conditioned: a sliding law through the band near the singular trim
#: curve can turn round-off into percent (docs/sweeps.md). A validation run with a metric beyond
#: the tolerance is run through the FMUs twice more with its start nudged by -NUDGE_MPS and
#: +NUDGE_MPS on the airspeed (``initial_dV_mps``, round-off of V); the metric is the run's own
#: conditioning, not an engine's error, when the engines differ by at most
#: ``CONDITIONING_FACTOR`` times the larger change those nudges make in the FMU engine itself
#: (one nudge alone is a poor estimate: on an ill-conditioned run -1e-12 m/s moved a metric
#: 30x more than +1e-12 m/s). A well-conditioned run moves by round-off, so a real
#: disagreement still fails.
NUDGE_MPS, CONDITIONING_FACTOR = 1e-12, 10.0
#: Samples each batch sweep re-runs through the FMUs: at least 3, or 2 % of the sweep.
VALIDATION_MIN_RUNS, VALIDATION_FRACTION = 3, 0.02


def _check_experiment(spec: SweepSpec, out_dir: Path, fmus: dict[str, str]) -> None:
    """Refuse to resume into a folder that holds another experiment (stop time, step, base
    schedule, plant, or another build of an FMU both use; ``fmus`` maps names to digests): a
    sample's id names only its controller and axis values, so the rows would mix. A controller
    added to the sweep is fine."""
    experiment = {
        "stop_time_s": spec.stop_time_s,
        "step_s": spec.step_s,
        "schedule": spec.schedule,
        "plant": spec.plant,
        "mode": spec.mode,
        "reference": {
            name: [c.kind, list(c.times_s), list(c.values)]
            for name, c in sorted(spec.reference.items())
        },
    }
    path, table = out_dir / "experiment.json", out_dir / "results.csv"
    if table.is_file() and table.stat().st_size:
        with open(table, newline="") as f:
            header = next(csv.reader(f), [])
        if tuple(header) != COLUMNS:
            raise SweepError(
                f"{table} has the columns of another version ({len(header)} "
                f"columns, not {len(COLUMNS)}): choose another --out"
            )
    if path.is_file() and table.is_file():
        held = json.loads(path.read_text())
        held_fmus = held.pop("fmus", {})
        held.setdefault("plant", "nonlinear")  # a folder from before sweeps had a plant
        held.setdefault("mode", "paper")  # ... or a mode
        held.setdefault("reference", {})  # ... or a base reference
        if held != json.loads(json.dumps(experiment)):
            raise SweepError(
                f"{out_dir} holds the results of another experiment ({held}); this "
                f"sweep is {experiment}: choose another --out"
            )
        changed = sorted(n for n in fmus if n in held_fmus and held_fmus[n] != fmus[n])
        if changed:
            raise SweepError(
                f"{out_dir} holds results of other builds of {', '.join(changed)}: "
                "choose another --out, or rebuild nothing"
            )
        fmus = {**held_fmus, **fmus}
    atomic_write(path, json.dumps({**experiment, "fmus": fmus}, indent=1))


def _preview_fmus(spec: SweepSpec, fmu_dir: Path, out_dir: Path) -> dict[str, Path]:
    """The controller FMUs of the preview samples, with the plans of their morphs."""
    from morphsim.plans import preview_fmus
    from morphsim.scenario import Run

    runs = [Run(s.id, s.controller, s.id, spec.run_parameters(s)) for s in spec.draw()
            if spec.preview(s)]  # fmt: skip
    morphs = [(r.schedule(), spec.step_s, 0.002) for r in runs]
    fmus, _ = preview_fmus([r.controller for r in runs], morphs, fmu_dir, out_dir / "preview-fmus")
    return {f"{CONTROLLER_FMUS[law]}.fmu": path for law, path in fmus.items()}


def _previews(spec: SweepSpec) -> bool:
    return spec.mode == "preview" or any(a.name == "mode" for a in spec.axes)


def _blobs(
    spec: SweepSpec, fmu_dir: Path, out_dir: Path | None = None
) -> tuple[dict[str, bytes], dict[str, str]]:
    """The FMUs the sweep needs, as bytes, and a digest of each (a preview sample's
    controller: its copy with the plans, :func:`_preview_fmus`, written under ``out_dir``)."""
    names = [
        "MorphingSchedule.fmu",
        f"{spec.aircraft_fmu}.fmu",
        *(f"{CONTROLLER_FMUS[c]}.fmu" for c in spec.controllers),
        *(["ReferenceCommand.fmu"] if spec.commanded else []),
    ]
    previews = _preview_fmus(spec, fmu_dir, out_dir or fmu_dir) if _previews(spec) else {}
    blobs = {}
    for name in names:
        path = previews.get(name, fmu_dir / name)
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found; run build_fmus.py --out {fmu_dir}")
        blobs[name] = path.read_bytes()
    return blobs, {name: hashlib.sha1(data).hexdigest()[:16] for name, data in blobs.items()}


def _client(workers: int | None, scheduler: str | None, security=None):
    from distributed import Client

    if scheduler:
        from morphsim.sweep.security import connection_failure

        try:
            client = Client(scheduler, security=security, timeout="30s")
        except OSError as exc:  # refused (TLS), unreachable, timed out: one line, no traceback
            raise ComputationError(connection_failure(scheduler, exc)) from None
        try:
            _check_workers(client, scheduler)
        except BaseException:
            client.close()
            raise
        return client, None
    cluster = local_cluster(workers)
    client = Client(cluster)
    from morphsim.sweep.worker import ignore_interrupts

    client.run(ignore_interrupts)  # the workers share our terminal: Ctrl-C is the client's
    return client, cluster


def _check_workers(client, address: str) -> None:
    """The FMUs travel to the workers, the task code does not: every worker must have the same
    morphsim installed. Probed with a standard-library function, importable anywhere."""
    from importlib.metadata import PackageNotFoundError, version

    ours = version("morphsim")
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError:
        raise ComputationError(
            f"the Dask cluster at {address} has had no worker for 60 s"
        ) from None
    try:
        theirs = client.run(version, "morphsim")
    except PackageNotFoundError:
        raise ComputationError(
            f"a worker of the Dask cluster at {address} does not have morphsim "
            f"installed; install morphsim {ours} in the workers' environment "
            "(python -m pip install <checkout or wheel>)"
        ) from None
    other = {w: v for w, v in theirs.items() if v != ours}
    if other:
        raise ComputationError(
            f"workers of the Dask cluster at {address} run another morphsim "
            f"({other}); this client has {ours}"
        )


def local_cluster(workers: int | None = None):
    """A :class:`distributed.LocalCluster` for sweeps: ``workers`` processes (default one per
    core) of one thread each, no dashboard, closing without a heartbeat's traceback
    (:class:`~morphsim.sweep.worker.QuietClose`)."""
    import dask
    from distributed import LocalCluster

    from morphsim.sweep.worker import QuietClose

    n = workers or os.cpu_count() or 1
    # One task per worker at a time (runs are long, so nothing is lost by not queueing ahead):
    # a worker that dies then takes only the run it was running with it. And a run whose worker
    # dies is not tried again on another (allowed-failures 0): a run that kills its worker would
    # kill every worker in turn, and with them the scattered FMUs the other runs need (they
    # were then cancelled); it fails as the worker's, and a resumed sweep tries it again.
    config = {
        "distributed.scheduler.worker-saturation": 1.0,
        "distributed.scheduler.allowed-failures": 0,
        # A worker's event loop wakes up every few ms for housekeeping, and each wake-up
        # takes the GIL from the run (measured: one 20 ms asyncio tick beside a run slowed it
        # by 8-20 %). Runs are long: wake up seldom.
        "distributed.worker.profile.enabled": False,
        "distributed.admin.system-monitor.gil.enabled": False,
        "distributed.admin.tick.interval": "1s",
        "distributed.admin.tick.limit": "30s",
        "distributed.worker.memory.monitor-interval": "1s",
        "distributed.admin.system-monitor.interval": "5s",
    }
    with dask.config.set(config):
        # The scheduler's HTTP server (health routes) on a free port, not 8787.
        return LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": ":0"},
            silence_logs=40,
            plugins=[QuietClose()],
        )


def run_sweep(
    spec: SweepSpec,
    fmu_dir: str | Path,
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress=None,
    engine: str = "fmu",
    security=None,
) -> dict:
    """Run every sample of ``spec`` not yet in ``out_dir/results.csv``; returns a summary.

    ``{"total", "skipped", "ran", "failed", "interrupted", "wall_time_s", "table", "engine",
    "plant"}``, and for the batch engine ``"validation"`` (:func:`_compare`). Ctrl-C cancels
    the pending runs and returns with ``interrupted`` true; the table stays valid.
    ``progress``: a report function ``(label, done, total)`` (:mod:`morphsim.progress`), True
    for the default reporter on stderr, False or None for none; it counts the runs as they
    finish and logs the cluster's start and the batch engine's validation.
    ``security``: the :class:`distributed.security.Security` to connect to ``scheduler`` with
    (:func:`morphsim.sweep.security.cluster_security`); None: for a ``tls://`` scheduler, the
    TLS files of Dask's configuration, checked first.
    """
    from morphsim.progress import report_function
    from morphsim.sweep.security import cluster_security

    fmu_dir, out_dir = Path(fmu_dir), Path(out_dir)
    if engine not in ENGINES:
        raise InputError(f"engine = {engine!r} is not one of {', '.join(ENGINES)}")
    if workers is not None and scheduler:
        raise InputError(
            "workers and scheduler exclude each other: an existing cluster has its own workers"
        )
    if security is not None and not scheduler:
        raise InputError("security applies to an existing cluster: give its scheduler too")
    if security is None:
        security = cluster_security(scheduler)  # a tls:// scheduler's files from the config
    out_dir.mkdir(parents=True, exist_ok=True)
    table = out_dir / "results.csv"
    if engine == "batch" and _previews(spec):
        report_function(progress)(
            f"{spec.name}: the batch engine flies the paper mode only; this sweep's preview "
            "samples re-plan in flight, so the FMU engine runs them all"
        )
        engine = "fmu"
        summary_engine_note = "preview samples: the FMU engine"
    elif engine == "batch" and spec.commanded:
        report_function(progress)(
            f"{spec.name}: the batch engine flies no reference command; this sweep's commanded "
            "samples (the ReferenceCommand FMU and command shaping) run on the FMU engine"
        )
        engine = "fmu"
        summary_engine_note = "commanded samples: the FMU engine"
    else:
        summary_engine_note = None
    blobs, fmus = _blobs(spec, fmu_dir, out_dir)
    _check_experiment(spec, out_dir, fmus)
    digest = hashlib.sha1("".join(fmus[n] for n in sorted(fmus)).encode()).hexdigest()[:16]
    samples = spec.draw()
    done_ids = {r["id"] for r in read_table(table) if not _lost_to_a_worker(r)}
    todo = [s for s in samples if s.id not in done_ids]
    (out_dir / "samples.json").write_text(json.dumps([s.to_dict() for s in samples], indent=1))
    summary = {
        "total": len(samples),
        "skipped": len(samples) - len(todo),
        "ran": 0,
        "failed": 0,
        "interrupted": False,
        "table": str(table),
        **(
            {
                "hold_test": "a command within its step-response limits, the other channel's "
                "|dV| < 1 m/s or |dH| < 1 m"
            }
            if spec.commanded
            else {}
        ),
        "engine": engine,
        "plant": spec.plant,
        "mode": spec.mode,
    }
    if summary_engine_note:
        summary["engine_note"] = summary_engine_note
    t0 = time.perf_counter()
    if todo or engine == "batch":
        _repair(table)
        report = report_function(progress)
        label = f"{spec.name}: runs ({engine} engine, {spec.plant} plant)"
        client = cluster = None
        try:
            where = f"connecting to {scheduler}" if scheduler else "starting a local cluster"
            report(f"{spec.name}: {len(todo)} of {len(samples)} samples to run; {where}")
            client, cluster = _client(workers, scheduler, security)

            def count(done: int, total: int) -> None:
                report(label, done, total)

            if engine == "fmu":
                if todo:
                    lost = _stream(client, spec, todo, blobs, digest, table, summary,
                                   count)  # fmt: skip
                    _retry_lost(client, spec, lost, blobs, digest, table, summary)
            else:
                # The validation runs go to the cluster first, so that they share the workers
                # with the batch chunks instead of following them.
                chosen = _validation_samples(spec, samples)
                checks = _submit_fmu_runs(client, spec, chosen, blobs, digest, "validate")
                if todo:
                    _stream(client, spec, todo, blobs, digest, table, summary, count,
                            batch=True)  # fmt: skip
                summary["validation"] = _validate(client, spec, chosen, checks, blobs, digest,
                                                  table, report)  # fmt: skip
        except KeyboardInterrupt:  # also while the cluster starts: the table stays valid
            summary["interrupted"] = True
        finally:
            # The client first (it leaves the scheduler), then our cluster, even if the client's
            # close fails: a cluster left open is closed at exit, under its workers' heartbeats.
            try:
                if client is not None:
                    client.close()
            finally:
                if cluster is not None:
                    cluster.close()
    summary["wall_time_s"] = time.perf_counter() - t0
    return summary


def _stream(
    client,
    spec: SweepSpec,
    todo: list,
    blobs: dict,
    digest: str,
    table: Path,
    summary: dict,
    count: Callable[[int, int], None] | None,
    batch: bool = False,
    tag: str = "run",
) -> list:
    """Submit ``todo``, one run per task (FMU engine) or in batch chunks, and append the rows
    to ``table`` as each task finishes (``tag`` names the tasks: a retry needs new keys).
    Returns the samples lost with their worker."""
    if not batch:
        tasks = _submit_fmu_runs(client, spec, todo, blobs, digest, tag)
        return _collect(client, {f: [s] for f, s in zip(tasks, todo, strict=True)}, table,
                        summary, count, len(todo))  # fmt: skip
    from morphsim.sweep.worker import run_chunk

    shared = _share(client, blobs)
    futures = {}
    for chunk in _chunks(spec, todo, sum(client.nthreads().values())):
        future = client.submit(
            run_chunk,
            chunk[0].controller,
            [s.to_dict() for s in chunk],
            [spec.run_parameters(s) for s in chunk],
            shared,
            digest,
            spec.stop_time_s,
            spec.step_s,
            spec.plant,
            pure=False,
            key=f"batch-{chunk[0].id}-{len(chunk)}-{digest}",
            retries=0,
        )
        futures[future] = chunk
    return _collect(client, futures, table, summary, count, len(todo))


def _share(client, blobs: dict[str, bytes]) -> dict:
    """The FMUs on every worker: ``name -> future``, under keys of this call alone.

    Scattered as a dict, they would be keyed by their names: a retry's scatter would then reuse
    the keys of FMUs lost with a dead worker, and the scheduler could count the retry's FMUs as
    that lost data (seen once, in a fresh clone's tests: "computation on lost data ...
    missing dependency AISMC.fmu"). Unhashed, every scatter's keys are new."""
    futures = client.scatter(list(blobs.values()), broadcast=True, hash=False)
    return dict(zip(blobs, futures, strict=True))


def _retry_lost(client, spec: SweepSpec, lost: list, blobs, digest, table: Path, summary) -> None:
    """Run once more, one at a time, the runs a dying worker took with it: a run that kills its
    worker can take a run the scheduler had just given that worker along; alone, that run
    completes, and the one that kills its worker is lost again (a resumed sweep retries it)."""
    for sample in lost:
        summary["ran"] -= 1  # the retry's row replaces the lost one
        summary["failed"] -= 1
        _stream(client, spec, [sample], blobs, digest, table, summary, None, tag="retry")


def _collect(client, futures: dict, table: Path, summary, count, total: int) -> list:
    """Append the rows of each finished task (future -> its samples; a task returns one record
    or a list, one per sample) to ``table`` as it finishes; Ctrl-C cancels the rest. Returns
    the samples of the tasks lost with their worker."""
    from distributed import as_completed

    lost_samples: list = []
    if count is not None:
        count(0, total)  # the clock of the ETA starts here
    try:
        done = 0
        with _appended(table) as f:
            for future in as_completed(futures):
                samples = futures[future]
                try:
                    records = future.result()
                except KeyboardInterrupt:
                    raise
                except BaseException as exc:  # the worker died, the task was lost or cancelled
                    lost = {"status": "failed", "worker": "",
                            "error": f"{WORKER_ERROR}{type(exc).__name__}: {exc}"}  # fmt: skip
                    records = [lost] * len(samples)
                    lost_samples.extend(samples)
                if isinstance(records, dict):
                    records = [records]
                f.write("".join(_row(s.to_dict(), r) for s, r in zip(samples, records,
                                                                     strict=True)))  # fmt: skip
                f.flush()
                os.fsync(f.fileno())
                done += len(samples)
                summary["ran"] += len(samples)
                summary["failed"] += sum(r["status"] != "ok" for r in records)
                if count is not None:
                    count(done, total)
    except KeyboardInterrupt:
        if futures:
            client.cancel(list(futures))
        raise
    return lost_samples


def _chunks(spec: SweepSpec, todo: list, workers: int) -> list[list]:
    """The samples in batch chunks: one controller, one set of controller parameters and
    schedule profile per chunk (a law's gains are the same on every lane), at most
    :data:`~morphsim.sweep.batch.CHUNK_LANES` lanes, and small enough that every worker
    gets one."""
    from morphsim.sweep.batch import CHUNK_LANES

    groups: dict[str, list] = {}
    for s in todo:
        p = spec.run_parameters(s)
        key = json.dumps([s.controller, p["controller"], p["schedule"].get("profile")],
                         sort_keys=True)  # fmt: skip
        groups.setdefault(key, []).append(s)
    size = min(CHUNK_LANES, max(1, math.ceil(len(todo) / max(workers, 1))))
    return [g[i : i + size] for g in groups.values() for i in range(0, len(g), size)]


_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def same_error(a: str, b: str, rtol: float = VALIDATION_TOLERANCE["rtol"]) -> bool:
    """Whether two errors say the same, their numbers equal to ``rtol``: a failed run's message
    prints its last state, whose last digits are the engines' round-off (a lane that diverges
    for 35 s ends 3e-14 apart)."""
    if a == b:
        return True
    if _NUMBER.split(a) != _NUMBER.split(b):
        return False
    pairs = zip(_NUMBER.findall(a), _NUMBER.findall(b), strict=True)
    return all(abs(float(x) - float(y)) <= rtol * abs(float(y)) for x, y in pairs)


def _validation_samples(spec: SweepSpec, samples: list) -> list:
    """The samples a batch sweep re-runs through the FMUs: a random 2 % (at least 3, at most
    all), drawn with the spec's seed, so that a resumed sweep validates the same ones."""
    count = min(len(samples), max(VALIDATION_MIN_RUNS,
                                  math.ceil(VALIDATION_FRACTION * len(samples))))  # fmt: skip
    rng = np.random.default_rng([spec.seed, 17])
    return [samples[i] for i in sorted(rng.choice(len(samples), size=count, replace=False))]


def _validate(client, spec: SweepSpec, chosen: list, checks: list, blobs, digest, table: Path,
              report) -> dict:  # fmt: skip
    """The batch rows of ``chosen`` against their FMU runs (the futures ``checks``), with the
    conditioning of those beyond the tolerance measured by nudged FMU runs (:func:`_compare`)."""
    report(f"{spec.name}: checking {len(chosen)} batch runs against the FMUs")
    records = client.gather(checks)
    check = _compare(chosen, records, table)
    beyond = [s for s in chosen if s.id in check["beyond"]]
    if not beyond:
        return check
    report(f"{spec.name}: {len(beyond)} beyond the tolerance; their own conditioning, with the "
           f"start nudged by +-{NUDGE_MPS:g} m/s")  # fmt: skip
    futures = [_submit_fmu_runs(client, spec, beyond, blobs, digest, f"nudge{sign:+d}",
                                nudge_mps=sign * NUDGE_MPS) for sign in (-1, 1)]  # fmt: skip
    below, above = (client.gather(f) for f in futures)
    nudged = {s.id: [b, a] for s, b, a in zip(beyond, below, above, strict=True)}
    return _compare(chosen, records, table, nudged)


def _nudged(parameters: dict, dV_mps: float) -> dict:
    """``parameters`` with the aircraft's start moved by ``dV_mps`` on the airspeed."""
    aircraft = dict(parameters["aircraft"])
    aircraft["initial_dV_mps"] = aircraft.get("initial_dV_mps", 0.0) + dV_mps
    return {**parameters, "aircraft": aircraft}


def _submit_fmu_runs(client, spec: SweepSpec, samples: list, blobs, digest, tag: str,
                     nudge_mps: float = 0.0) -> list:  # fmt: skip
    from morphsim.sweep.worker import run_sample

    shared = _share(client, blobs)
    return [
        client.submit(
            run_sample,
            s.to_dict(),
            _nudged(spec.run_parameters(s), nudge_mps) if nudge_mps else spec.run_parameters(s),
            shared,
            digest,
            spec.stop_time_s,
            spec.step_s,
            spec.plant,
            pure=False,
            key=f"{tag}-{s.id}-{digest}",
            retries=0,
        )
        for s in samples
    ]


def _compare(
    chosen: list, fmu_records: list[dict], table: Path, nudged: dict[str, dict] | None = None
) -> dict:
    """The batch rows of ``chosen`` against their FMU runs.

    ``{"runs", "ids", "tolerance", "largest_difference", "largest_relative_difference",
    "mismatches", "beyond", "ill_conditioned", "passed"}``: the largest difference of every
    metric over the runs, every disagreement beyond :data:`VALIDATION_TOLERANCE` (a status, an
    error, a metric), and the ids with a metric beyond it. ``nudged`` maps some of those ids to
    their FMU runs with the start nudged (by -:data:`NUDGE_MPS` and +:data:`NUDGE_MPS`): a metric
    within :data:`CONDITIONING_FACTOR` times the larger of the nudges' own changes goes to
    ``ill_conditioned`` instead of ``mismatches``.
    """
    nudged = nudged or {}
    rows = {r["id"]: r for r in read_table(table)}
    rtol, atol = VALIDATION_TOLERANCE["rtol"], VALIDATION_TOLERANCE["atol"]
    largest = dict.fromkeys((*METRIC_KEYS, *DIAGNOSTICS[1:]), 0.0)
    relative = dict(largest)
    mismatches, beyond, conditioned = [], set(), []
    for s, fmu in zip(chosen, fmu_records, strict=True):
        row = rows.get(s.id)
        if row is None:
            mismatches.append(f"{s.id}: no batch row")
            continue
        if fmu["status"] != row["status"] or not same_error(row["error"], fmu.get("error") or ""):
            theirs = f"FMUs {fmu['status']} ({fmu.get('error') or 'no error'})"
            mismatches.append(
                f"{s.id}: batch {row['status']} ({row['error'] or 'no error'}), {theirs}"
            )
        metrics = fmu.get("metrics") or {}
        for key in largest:
            if key not in metrics or row.get(key) in (None, ""):
                continue
            a, b = float(row[key]), float(metrics[key])
            diff = abs(a - b)
            largest[key] = max(largest[key], diff)
            ratio = diff / abs(b) if b else (0.0 if a == b else math.inf)
            relative[key] = max(relative[key], ratio)
            if diff <= rtol * abs(b) + atol:
                continue
            beyond.add(s.id)
            text = f"{s.id}: {key} batch {a!r}, FMUs {b!r} (difference {diff:.3g})"
            own = _own_change(nudged.get(s.id), fmu, key)
            if own is not None and diff <= CONDITIONING_FACTOR * own:
                conditioned.append(f"{text}; the FMU run itself moves {own:.3g} for a "
                                   f"+-{NUDGE_MPS:g} m/s nudge of its start")  # fmt: skip
            else:
                mismatches.append(text)
    return {
        "runs": len(chosen),
        "ids": [s.id for s in chosen],
        "tolerance": dict(VALIDATION_TOLERANCE),
        "largest_difference": largest,
        "largest_relative_difference": relative,
        "mismatches": mismatches,
        "beyond": sorted(beyond),
        "ill_conditioned": conditioned,
        "passed": not mismatches,
    }


def _own_change(nudged: list[dict] | None, fmu: dict, key: str) -> float | None:
    """How far the nudged FMU runs moved ``key`` from the FMU run, the larger (None: no
    comparable run: a nudged run that ended otherwise, or none)."""
    reference, changes = float((fmu.get("metrics") or {})[key]), []
    for run in nudged or ():
        value = (run.get("metrics") or {}).get(key)
        if run["status"] != fmu["status"] or value is None:
            return None
        changes.append(abs(float(value) - reference))
    return max(changes, default=None)
