"""Sweeps on clusters: local clusters that close without a worker's traceback."""

from __future__ import annotations

import asyncio

import pytest

from morphsim.sweep.runner import run_sweep
from morphsim.sweep.spec import parse_sweep

SHORT = {
    "name": "short",
    "controllers": ["hinf"],
    "experiment": {"stop_time_s": 4.0},
    "schedule": {"start_time_s": 1.0, "duration_s": 2.0},
    "sampling": {"method": "grid"},
    "axes": {"delta_CM": {"values": [-0.1, 0.1]}},
}
#: What a worker prints when its heartbeat fails, and any traceback at all.
NOISE = ("Traceback", "Failed to communicate")


@pytest.fixture
def slow_heartbeat_replies(monkeypatch):
    """A scheduler that answers a worker's heartbeat 0.95 s late (0.5 s apart, so one is almost
    always in flight), as a loaded machine does now and then: a worker closing meets it."""
    from distributed import Scheduler

    start = Scheduler.__init__

    def init(self, *args, **kwargs):
        start(self, *args, **kwargs)
        reply = self.handlers["heartbeat_worker"]

        async def late(**kwargs):
            await asyncio.sleep(0.95)
            return reply(**kwargs)

        self.handlers["heartbeat_worker"] = late

    monkeypatch.setattr(Scheduler, "__init__", init)


@pytest.mark.parametrize("engine", ["fmu", "batch"])
def test_a_local_cluster_closes_without_a_workers_traceback(engine, fmu_dir, tmp_path, capfd,
                                                            slow_heartbeat_replies):  # fmt: skip
    """Each worker's heartbeat is in flight when the sweep closes its LocalCluster; the workers
    (processes that write to this test's stderr, captured at the file descriptor) print no
    "Failed to communicate with scheduler during heartbeat" traceback. Without
    :class:`~morphsim.sweep.worker.QuietClose` both workers print one, nearly every time."""
    summary = run_sweep(parse_sweep(SHORT), fmu_dir, tmp_path / engine, workers=2, engine=engine,
                        progress=False)  # fmt: skip
    assert summary["ran"] == 2 and summary["failed"] == 0
    err = capfd.readouterr().err
    assert not any(noise in err for noise in NOISE), err
