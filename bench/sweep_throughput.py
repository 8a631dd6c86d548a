"""Benchmark: sweep throughput (runs per minute) with 1 and 2 local Dask workers, and the same
sweep on a real localhost cluster (``dask scheduler`` + two ``dask worker`` processes).

Run: ``python bench/sweep_throughput.py [--fmus DIR] [--samples 12] [--stop 20]``. The sweep is
AISMC over a Latin hypercube in Delta C_L and Delta C_M on the paper's morph (shortened to
``--stop`` s). Wall times include starting the cluster (a few seconds); the rate per run is
the sum of the runs' own wall times over the number of workers. The localhost cluster's table
must equal the LocalCluster's, run by run. Target: 2 workers >= 1.8x the runs per minute of 1
on 2 cores (wall time, start-up included).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = 1.8


def _spec(samples: int, stop: float):
    from morphsim.sweep.spec import parse_sweep

    return parse_sweep({
        "name": "bench", "controllers": ["aismc"], "seed": 11,
        "experiment": {"stop_time_s": stop},
        "schedule": {"start_time_s": 2.0, "duration_s": 10.0},
        "sampling": {"method": "lhs", "samples": samples},
        "axes": {"delta_CL": {"range": [-0.2, 0.2]}, "delta_CM": {"range": [-0.2, 0.2]}},
    })  # fmt: skip


def _busy_rate(rows: list[dict], workers: int) -> float:
    """Runs per minute from the runs' own wall times: the rate without cluster start-up."""
    busy = sum(float(r["wall_time_s"]) for r in rows)
    return 60.0 * len(rows) * workers / busy if busy > 0 else 0.0


def _local(spec, fmus: Path, out: Path, workers: int) -> tuple[float, list[dict]]:
    from morphsim.sweep.runner import read_table, run_sweep

    summary = run_sweep(spec, fmus, out, workers=workers, progress=False)
    return summary["wall_time_s"], read_table(out / "results.csv")


def _cluster(spec, fmus: Path, out: Path) -> tuple[float, list[dict]]:
    from morphsim.sweep.runner import read_table, run_sweep

    dask = shutil.which("dask")
    file = out.parent / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    command = [dask, "scheduler", "--scheduler-file", str(file), "--no-dashboard", "--host",
               "127.0.0.1", "--port", "0"]  # fmt: skip
    procs = [subprocess.Popen(command, **quiet)]
    try:
        while not file.is_file():
            time.sleep(0.2)
        address = json.loads(file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1",
                                           "--no-dashboard", "--local-directory",
                                           str(out.parent / "workers")], **quiet))  # fmt: skip
        from distributed import Client

        with Client(address) as client:
            client.wait_for_workers(2, timeout=60)
        summary = run_sweep(spec, fmus, out, scheduler=address, progress=False)
        return summary["wall_time_s"], read_table(out / "results.csv")
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, help="folder of built FMUs (default: build now)")
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--samples", type=int, default=12)
    parser.add_argument("--stop", type=float, default=20.0, help="stop time of each run, s")
    args = parser.parse_args(argv)
    spec = _spec(args.samples, args.stop)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fmus = args.fmus
        if fmus is None:
            from morphsim.paper import load_build_fmus

            fmus = tmp / "fmus"
            load_build_fmus().build_all(fmus, args.design)
        results = {}
        for workers in (1, 2):
            results[workers] = _local(spec, fmus, tmp / f"local{workers}", workers)
        cluster_wall, cluster_rows = _cluster(spec, fmus, tmp / "cluster")
    print(f"sweep: {args.samples} AISMC runs of {args.stop:g} s (2 ms)")
    print(f"{'':<28}{'wall s':>8}{'runs/min':>10}{'runs/min w/o start-up':>23}")
    rate = {}
    cases = [
        ("LocalCluster, 1 worker", 1, results[1]),
        ("LocalCluster, 2 workers", 2, results[2]),
        ("localhost cluster, 2 workers", 2, (cluster_wall, cluster_rows)),
    ]
    for label, n, (wall, rows) in cases:
        rate[label] = 60.0 * len(rows) / wall
        print(f"{label:<28}{wall:>8.1f}{rate[label]:>10.1f}{_busy_rate(rows, n):>23.1f}")
    speedup = rate["LocalCluster, 2 workers"] / rate["LocalCluster, 1 worker"]
    print(f"2 workers / 1 worker: {speedup:.2f}x (target >= {TARGET})")
    local = {r["id"]: r for r in results[2][1]}
    same = len(cluster_rows) == len(local) == args.samples and all(
        r["id"] in local and local[r["id"]]["max_abs_dH_m"] == r["max_abs_dH_m"]
        and local[r["id"]]["status"] == r["status"] for r in cluster_rows)  # fmt: skip
    print(f"localhost cluster table equals the LocalCluster's: {same} ({len(cluster_rows)} runs)")
    sys.stdout.flush()
    os._exit(0 if speedup >= TARGET and same else 1)


if __name__ == "__main__":
    main()
