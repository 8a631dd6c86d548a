"""The generic master on FMUs that have nothing to do with the aircraft (built here with
pythonfmu), whose coupled solution is known in closed form; and its failure handling."""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fmu_helpers import build_python_fmu
from morphsim.cosim import CosimInputError, load, run, simulate
from morphsim.cosim.algorithms import GaussSeidel, Jacobi
from morphsim.cosim.observers import Recorder
from morphsim.cosim.ssp import Component, Connection, write_ssp

INTEGRATOR = textwrap.dedent('''
    class Integrator(Fmi2Slave):
        """x' = u with u held over a step: x(t + h) = x(t) + h u (exact)."""
        description = "integrator"
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.x0, self.u, self.x = 1.0, 0.0, 1.0
            fixed = Fmi2Variability.fixed
            self.register_variable(Real("x0", causality=Fmi2Causality.parameter,
                                        variability=fixed, description="initial state"))
            self.register_variable(Real("u", causality=Fmi2Causality.input, description="rate"))
            self.register_variable(Real("x", causality=Fmi2Causality.output,
                                        initial=Fmi2Initial.exact, description="state"))
        def exit_initialization_mode(self):
            self.x = self.x0
        def do_step(self, t, h):
            self.x += h * self.u
            return True
''')

GAIN = textwrap.dedent('''
    class Gain(Fmi2Slave):
        """y = -k v, direct feedthrough; from t = |k| / 4 on doStep returns False (pythonfmu:
        fmi2Discard with fmi2Terminated): with k > 10 after logging an error (a failure, as our
        FMUs report one), with k < -10 without (a request to end the run)."""
        description = "gain"
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.k, self.v = 2.0, 0.0
            fixed = Fmi2Variability.fixed
            self.register_variable(Real("k", causality=Fmi2Causality.parameter,
                                        variability=fixed, description="gain"))
            self.register_variable(Real("v", causality=Fmi2Causality.input, description="in"))
            self.register_variable(Real("y", causality=Fmi2Causality.output,
                                        initial=Fmi2Initial.exact, description="out",
                                        getter=lambda: -self.k * self.v))
        def do_step(self, t, h):
            if abs(self.k) > 10 and t >= abs(self.k) * 0.25 - 1e-9:
                if self.k > 0:
                    self.log(f"gain cannot step from t = {t:g}", Fmi2Status.error)
                return False
            return True
''')


def _build_fmus(out: Path) -> dict[str, Path]:
    # The integrator's output has no direct feedthrough (pythonfmu cannot declare it).
    return {
        name: build_python_fmu(out, name, code, feedthrough=feedthrough)
        for name, code, feedthrough in (
            ("mtest_integrator", INTEGRATOR, False),
            ("mtest_gain", GAIN, True),
        )
    }


@pytest.fixture(scope="module")
def toy_fmus(tmp_path_factory):
    return _build_fmus(tmp_path_factory.mktemp("toy"))


def _loop(toy_fmus, tmp_path, k: float, archive: bool = True) -> Path:
    comps = [Component("integrator", toy_fmus["mtest_integrator"], {"x0": 2.0}),
             Component("gain", toy_fmus["mtest_gain"], {"k": k})]  # fmt: skip
    conns = [Connection("integrator", "x", "gain", "v"), Connection("gain", "y", "integrator", "u")]
    name = f"loop_{k:g}" + (".ssp" if archive else "")
    return write_ssp(tmp_path / name, "loop", comps, conns, 0.0, 1.0)


@pytest.mark.parametrize("archive", [True, False])
def test_feedback_loop_matches_its_closed_form(toy_fmus, tmp_path, archive):
    """x' = -k x, Gauss-Seidel with a held input: x_n = x0 (1 - k h)^n, to rounding.

    x0 = 2 and k = 3 come from the SSP's parameter sets (the FMUs' defaults are 1 and 2)."""
    ssp = _loop(toy_fmus, tmp_path, 3.0, archive)
    result = run(ssp, step=0.01, out=tmp_path / "loop.csv")
    assert result.status == "ok" and result.error is None
    n = np.arange(len(result.times))
    np.testing.assert_allclose(result.times, n * 0.01, atol=1e-12)
    np.testing.assert_allclose(result.column("integrator.x"), 2.0 * 0.97**n, rtol=1e-12)
    np.testing.assert_allclose(result.column("gain.y"), -6.0 * 0.97**n, rtol=1e-12)
    csv = (tmp_path / "loop.csv").read_text().splitlines()
    assert csv[0] == "time,integrator.x,gain.y" and len(csv) == 102
    meta = json.loads((tmp_path / "loop.json").read_text())
    assert meta["status"] == "ok" and set(meta["fmu_guids"]) == {"integrator", "gain"}
    assert meta["step"] == 0.01 and meta["algorithm"].startswith("Gauss-Seidel")


def test_jacobi_lags_the_feedthrough_by_one_step(toy_fmus, tmp_path):
    """Jacobi reads y = -k v before v is set, so u_n = -k x_n-1: x_n+1 = x_n - k h x_n-1.

    x_-1 is what the integrator showed during initialization: its default 1 (it takes x0 = 2
    on leaving initialization mode)."""
    result = run(_loop(toy_fmus, tmp_path, 3.0), step=0.01, algorithm="jacobi")
    assert result.status == "ok" and result.metadata["algorithm"] == "Jacobi"
    x = [2.0, 2.0 - 0.03 * 1.0]
    while len(x) < len(result.times):
        x.append(x[-1] - 0.03 * x[-2])
    np.testing.assert_allclose(result.column("integrator.x"), x, rtol=1e-12)
    with pytest.raises(CosimInputError, match="'euler' is not one of"):
        run(_loop(toy_fmus, tmp_path, 3.0), step=0.01, algorithm="euler")


def test_a_loaded_system_is_reset_for_the_next_run_with_new_parameters(toy_fmus, tmp_path):
    """Load once, run three times (fmi2Reset between): each run is a fresh closed form."""
    system = load(_loop(toy_fmus, tmp_path, 3.0))
    try:
        for k, x0 in ((3.0, 2.0), (5.0, 1.5), (3.0, 2.0)):
            system.reset({"gain": {"k": k}, "integrator": {"x0": x0}})
            result = simulate(system, step=0.01)
            n = np.arange(len(result.times))
            np.testing.assert_allclose(result.column("integrator.x"), x0 * (1 - 0.01 * k) ** n,
                                       rtol=1e-12)  # fmt: skip
        system.reset()  # the SSP's own parameter values again: k = 3, x0 = 2
        x = simulate(system, step=0.01).column("integrator.x")
        np.testing.assert_allclose(x, 2.0 * 0.97 ** np.arange(len(x)), rtol=1e-12)
        with pytest.raises(CosimInputError, match=r"no component \['pump'\]"):
            system.reset({"pump": {"k": 1.0}})
    finally:
        system.close()


def test_exchange_order_puts_the_feedthrough_after_its_input(toy_fmus, tmp_path):
    system = load(_loop(toy_fmus, tmp_path, 2.0))
    try:
        order = GaussSeidel(system).order
        assert [str(c) for c in order] == ["integrator.x -> gain.v", "gain.y -> integrator.u"]
        assert {c.type for c in order} == {"Real"}
        # Jacobi keeps the SSD's order: nothing to sort when every output is read first.
        assert [str(c) for c in system.connections] == ["integrator.x -> gain.v",
                                                        "gain.y -> integrator.u"]  # fmt: skip
        assert isinstance(Jacobi(system), Jacobi) and not isinstance(Jacobi(system), GaussSeidel)
    finally:
        system.close()


@pytest.mark.parametrize("k, status", [(11.0, "failed"), (-11.0, "terminated")])
def test_a_failing_or_ending_fmu_stops_the_run_and_keeps_the_results(toy_fmus, tmp_path, k,
                                                                     status):  # fmt: skip
    """From t = 2.75 s the toy gain with k = 11 fails (fmi2Error), with k = -11 asks to end."""
    comps = [
        Component("integrator", toy_fmus["mtest_integrator"], {"x0": 1.0}),
        Component("gain", toy_fmus["mtest_gain"], {"k": k}),
    ]
    conns = [Connection("integrator", "x", "gain", "v"), Connection("gain", "y", "integrator", "u")]
    ssp = write_ssp(tmp_path / "fail.ssp", "fail", comps, conns, 0.0, 4.0)
    result = run(ssp, step=0.05, out=tmp_path / "fail.csv")
    assert result.status == status
    if status == "failed":
        assert "t = 2.75" in result.error and "gain cannot step" in result.error
    else:
        assert result.error is None
    assert result.last_good_time == pytest.approx(2.75)
    assert len(result.times) == 56 and np.all(np.isfinite(result.values))
    meta = json.loads((tmp_path / "fail.json").read_text())
    assert meta["status"] == status
    if status == "terminated":
        assert (meta["terminated_by"], meta["terminated_at"]) == ("gain", pytest.approx(2.75))
    assert len((tmp_path / "fail.csv").read_text().splitlines()) == 57


def test_bad_systems_are_refused_with_the_part_named(toy_fmus, tmp_path):
    with pytest.raises(CosimInputError, match=r"neither an \.ssp archive nor a folder"):
        run(tmp_path / "missing")
    comps = [Component("integrator", toy_fmus["mtest_integrator"]),
             Component("gain", toy_fmus["mtest_gain"])]  # fmt: skip
    bad = write_ssp(tmp_path / "bad.ssp", "bad", comps,
                    [Connection("gain", "v", "integrator", "u")], 0.0, 1.0)  # fmt: skip
    with pytest.raises(CosimInputError, match="does not join an output to an input"):
        run(bad, step=0.1)
    assert math.isfinite(run(_loop(toy_fmus, tmp_path, 2.0), step=0.5).times[-1])


class _Times:
    """An observer that keeps only the communication points it is shown."""

    def start(self, system, points: int) -> None:
        self.points, self.seen = points, []

    def observe(self, t: float) -> None:
        self.seen.append(t)


def test_observers_see_every_communication_point(toy_fmus, tmp_path):
    """Any observers replace the default Recorder; the result holds the first Recorder's."""
    system = load(_loop(toy_fmus, tmp_path, 3.0))
    try:
        default = simulate(system, step=0.1)
        system.reset()
        times, recorder = _Times(), Recorder()
        result = simulate(system, step=0.1, observers=[times, recorder])
        assert times.points == 11 and times.seen == list(result.times)
        assert result.columns == default.columns
        np.testing.assert_array_equal(result.values, default.values)
        system.reset()
        bare = simulate(system, step=0.1, observers=[times])
        assert bare.status == "ok" and bare.columns == [] and len(bare.times) == 0
        assert len(times.seen) == 11
    finally:
        system.close()


def test_errors_are_on_the_morphsim_hierarchy(toy_fmus, tmp_path):
    from morphsim.cosim import CosimError
    from morphsim.errors import ComputationError, InputError

    assert issubclass(CosimInputError, InputError) and issubclass(CosimError, ComputationError)
    with pytest.raises(InputError, match="must be a finite time after the start"):
        run(_loop(toy_fmus, tmp_path, 3.0), stop_time=-1.0)
