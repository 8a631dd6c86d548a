"""morphsim's FMI 2.0 export layer (fmus/native/fmi2_python.c) on a toy slave, through fmpy.

The toy FMU is written by pythonfmu's builder and given the binary build_fmus.py compiles, as
every morphsim FMU is; the tests call the FMI functions one by one, where the morphsim FMUs'
tests run whole simulations.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2LastSuccessfulTime,
    fmi2Terminated,
)

PROBE = textwrap.dedent('''
    from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
    from pythonfmu import String
    from pythonfmu.enums import Fmi2Initial, Fmi2Status


    class Probe(Fmi2Slave):
        """x' = 1; label "raise" makes doStep raise, stop_at >= 0 makes it refuse from then."""

        description = "probe of the FMI layer"

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.x, self.stop_at, self.n, self.flag = 0.0, -1.0, 0, False
            self.label, self.where = "start", str(kwargs.get("resources"))
            tunable = Fmi2Variability.tunable
            self.register_variable(Real("x", causality=Fmi2Causality.output,
                                        initial=Fmi2Initial.exact))
            self.register_variable(Real("stop_at", causality=Fmi2Causality.parameter,
                                        variability=tunable))
            discrete = Fmi2Variability.discrete
            self.register_variable(Integer("n", causality=Fmi2Causality.input,
                                           variability=discrete))
            self.register_variable(Boolean("flag", causality=Fmi2Causality.input,
                                           variability=discrete))
            self.register_variable(String("label", causality=Fmi2Causality.parameter,
                                          variability=tunable))
            self.register_variable(String("where", causality=Fmi2Causality.parameter,
                                          variability=tunable))
            self.log("constructed", Fmi2Status.ok)

        def do_step(self, t, h):
            if self.label == "raise":
                raise ZeroDivisionError(f"asked to raise at t = {t:g} s (100 %)")
            if 0 <= self.stop_at <= t:
                self.log(f"refusing the step at t = {t:g} s", Fmi2Status.warning)
                return False
            self.x += h
            return True
''')


def _toy_fmu(where: Path, module: str, source: str, model: str) -> dict:
    """A toy FMU written by pythonfmu's builder with morphsim's binary, unpacked: what
    FMU2Slave needs."""
    from pythonfmu.builder import FmuBuilder

    from morphsim.paper import load_build_fmus

    build_fmus = load_build_fmus()
    src = where / "src"
    src.mkdir()
    (src / f"{module}.py").write_text(source)
    options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
    fmu = Path(FmuBuilder.build_FMU(src / f"{module}.py", dest=src, **options))
    sys.modules.pop(module, None)
    while str(src) in sys.path:
        sys.path.remove(str(src))
    binary = build_fmus.compile_binary(where)
    ours = where / f"{model}.fmu"
    with zipfile.ZipFile(fmu) as a, zipfile.ZipFile(ours, "w") as b:
        for info in a.infolist():
            if not info.filename.startswith("binaries/"):
                b.writestr(info, a.read(info.filename))
        b.write(binary, f"binaries/linux64/{model}.so")
    md = read_model_description(str(ours))
    return {
        "guid": md.guid,
        "unzipDirectory": extract(str(ours), str(where / "unzipped")),
        "modelIdentifier": md.coSimulation.modelIdentifier,
        "vr": {v.name: v.valueReference for v in md.modelVariables},
    }


@pytest.fixture(scope="module")
def probe(tmp_path_factory) -> dict:
    """The toy FMU of PROBE, a plain pythonfmu slave."""
    return _toy_fmu(tmp_path_factory.mktemp("probe"), "mtest_probe", PROBE, "Probe")


class Probe:
    """One instance of the toy FMU and what it logged, (status, category, message)."""

    def __init__(
        self, probe: dict, logging_on: bool = True, name: str = "probe", log: list | None = None
    ) -> None:
        self.vr = probe["vr"]
        self.log: list[tuple[int, str, str]] = [] if log is None else log
        self.fmu = FMU2Slave(**{k: probe[k] for k in ("guid", "unzipDirectory", "modelIdentifier")},
                             instanceName=name)  # fmt: skip

        def logger(env, instance, status, category, message):
            self.log.append((int(status), (category or b"").decode(), message.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = defaultCallbacks.allocateMemory
        cb.freeMemory = defaultCallbacks.freeMemory
        self._callbacks = cb  # alive as long as the instance
        self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)

    def start(self) -> Probe:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        return self

    def x(self) -> float:
        return self.fmu.getReal([self.vr["x"]])[0]

    def messages(self, status: int | None = None) -> list[str]:
        return [m for s, _, m in self.log if status is None or s == status]

    def free(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_values_of_every_type_go_both_ways(probe):
    p = Probe(probe).start()
    vr = p.vr
    assert p.messages() == ["constructed"]  # the constructor's log reaches the host
    p.fmu.setInteger([vr["n"]], [-7])
    p.fmu.setBoolean([vr["flag"]], [True])
    p.fmu.setString([vr["label"]], ["é, ünïcode"])
    p.fmu.setReal([vr["stop_at"]], [2.5])
    assert p.fmu.getInteger([vr["n"]]) == [-7]
    assert p.fmu.getBoolean([vr["flag"]]) == [True]
    assert p.fmu.getReal([vr["stop_at"], vr["x"]]) == [2.5, 0.0]
    # Two strings in one call, both valid until the next call: one buffer of the instance.
    label, where = p.fmu.getString([vr["label"], vr["where"]])
    assert label.decode() == "é, ünïcode"
    assert Path(where.decode()) == Path(probe["unzipDirectory"]) / "resources"
    p.free()


def test_an_exception_is_logged_at_error_and_the_instance_lives_on(probe):
    """A Python exception: fmi2Error, the traceback logged with the FMI function's name, and
    the instance still answers (no Python object was released)."""
    p = Probe(probe).start()
    p.fmu.doStep(0.0, 0.5)
    p.fmu.setString([p.vr["label"]], ["raise"])
    with pytest.raises(FMICallException) as raised:
        p.fmu.doStep(0.5, 0.5)
    assert raised.value.status == 3  # fmi2Error
    (error,) = p.messages(3)
    assert error.startswith("fmi2DoStep: the Python slave raised an exception:\nTraceback")
    # The message is a printf format for the hosts that format it: '%' is doubled.
    assert error.endswith("ZeroDivisionError: asked to raise at t = 0.5 s (100 %%)")
    p.fmu.setString([p.vr["label"]], ["fine"])
    p.fmu.doStep(0.5, 0.5)
    assert p.x() == 1.0
    p.free()


def test_a_refused_step_is_a_discard_and_asks_to_terminate(probe):
    """do_step False: fmi2Discard, fmi2Terminated true and the last successful time the step's
    start (pythonfmu's meaning, which the master reads); fmi2Reset clears both."""
    p = Probe(probe).start()
    p.fmu.setReal([p.vr["stop_at"]], [0.2])
    assert not p.fmu.getBooleanStatus(fmi2Terminated)
    p.fmu.doStep(0.0, 0.1)
    p.fmu.doStep(0.1, 0.1)
    assert p.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(0.2)
    with pytest.raises(FMICallException) as raised:
        p.fmu.doStep(0.2, 0.1)
    assert raised.value.status == 2  # fmi2Discard
    assert p.messages(1) == ["refusing the step at t = 0.2 s"]
    assert p.fmu.getBooleanStatus(fmi2Terminated)
    assert p.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(0.2)
    p.fmu.reset()  # a new slave, as pythonfmu resets
    assert not p.fmu.getBooleanStatus(fmi2Terminated)
    assert p.x() == 0.0 and p.fmu.getReal([p.vr["stop_at"]]) == [-1.0]
    p.free()


def test_fmu_state_round_trips_directly_and_through_bytes(probe):
    p = Probe(probe).start()
    p.fmu.doStep(0.0, 0.25)
    state = p.fmu.getFMUstate()
    blob = p.fmu.serializeFMUstate(state)
    p.fmu.doStep(0.25, 0.25)
    assert p.x() == 0.5
    p.fmu.setFMUstate(state)
    assert p.x() == 0.25
    p.fmu.doStep(0.25, 0.5)
    again = p.fmu.deSerializeFMUstate(blob)
    p.fmu.setFMUstate(again)
    assert p.x() == 0.25
    # fmpy passes a state to reuse: it is overwritten, not leaked.
    p.fmu.doStep(0.25, 0.25)
    reused = p.fmu.deSerializeFMUstate(blob, state)
    assert reused.value == state.value
    p.fmu.setFMUstate(reused)
    assert p.x() == 0.25
    p.fmu.freeFMUstate(state)
    p.fmu.freeFMUstate(again)
    assert not state.value and not again.value  # freeFMUstate sets the pointer to NULL
    p.free()


def test_unsupported_functions_are_errors_and_other_statuses_discards(probe):
    p = Probe(probe).start()
    with pytest.raises(FMICallException) as raised:
        p.fmu.getDirectionalDerivative([p.vr["x"]], [p.vr["stop_at"]], [1.0])
    assert raised.value.status == 3
    with pytest.raises(FMICallException):
        p.fmu.cancelStep()
    with pytest.raises(FMICallException) as raised:
        p.fmu.getIntegerStatus(fmi2Terminated)
    assert raised.value.status == 2
    assert p.messages(3) == [
        "fmi2GetDirectionalDerivative is not supported by this FMU",
        "fmi2CancelStep is not supported by this FMU",
    ]
    p.free()


def test_with_logging_off_errors_still_reach_the_host(probe):
    p = Probe(probe, logging_on=False).start()
    p.fmu.setString([p.vr["label"]], ["raise"])
    with pytest.raises(FMICallException):
        p.fmu.doStep(0.0, 0.1)
    assert [s for s, _, _ in p.log] == [3]  # not "constructed" (fmi2OK), but the error
    p.fmu.setDebugLogging(True, ["logStatusWarning"])
    p.fmu.setString([p.vr["label"]], ["fine"])
    p.fmu.setReal([p.vr["stop_at"]], [0.0])
    with pytest.raises(FMICallException):
        p.fmu.doStep(0.0, 0.1)
    assert p.log[-1] == (1, "logStatusWarning", "refusing the step at t = 0 s")
    p.free()


def test_two_instances_are_independent_and_one_can_fail_to_instantiate(probe, tmp_path):
    a, b = Probe(probe, name="a").start(), Probe(probe, name="b").start()
    a.fmu.doStep(0.0, 1.0)
    assert (a.x(), b.x()) == (1.0, 0.0)
    a.free()
    b.fmu.doStep(0.0, 0.5)
    assert b.x() == 0.5
    b.free()
    # No slavemodule.txt: the instantiation fails with the reason logged, and nothing leaks.
    broken = dict(probe)
    folder = tmp_path / "broken"
    (folder / "resources").mkdir(parents=True)
    (folder / "binaries").symlink_to(Path(probe["unzipDirectory"]) / "binaries")
    broken["unzipDirectory"] = str(folder)
    log: list = []
    with pytest.raises(Exception, match="Failed to instantiate"):
        Probe(broken, log=log)
    ((status, _, message),) = log
    assert status == 3 and message.startswith("fmi2Instantiate: the Python slave raised")
    assert message.endswith(f"No such file or directory: '{folder / 'resources'}/slavemodule.txt'")


PLANNED = textwrap.dedent('''
    import json

    from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String


    class Planned(Fmi2Slave):
        """Reals r0..r19 with the optional real_reader / real_writer of morphsim's slaves;
        ``made`` (a String output) reports the plans made and how often they were called."""

        description = "probe of the FMI layer's plans"

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.made, self.calls = [], 0
            for i in range(20):
                setattr(self, f"r{i}", float(i))
                self.register_variable(Real(f"r{i}", causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.tunable))
            self.register_variable(String("made", causality=Fmi2Causality.output,
                                          variability=Fmi2Variability.discrete,
                                          getter=lambda: json.dumps([self.made, self.calls])))

        def _plan(self, kind, vrs, call):
            vrs = list(vrs)
            self.made.append([kind, vrs])
            if self.r19 < 0.0:  # asked to fail
                raise RuntimeError("no plan today")

            def plan(*values):
                self.calls += 1
                return call(self, vrs, *values)

            return plan

        def do_step(self, t, h):
            return True

        def real_reader(self, vrs):
            return self._plan("reader", vrs, Fmi2Slave.get_real)

        def real_writer(self, vrs):
            return self._plan("writer", vrs, Fmi2Slave.set_real)
''')


@pytest.fixture(scope="module")
def planned(tmp_path_factory) -> dict:
    """The toy FMU of PLANNED, a slave that makes plans."""
    return _toy_fmu(tmp_path_factory.mktemp("planned"), "mtest_planned", PLANNED, "Planned")


def _made(p: Probe) -> list:
    return json.loads(p.fmu.getString([p.vr["made"]])[0])


def test_a_plan_is_made_once_per_array_and_called_at_each_get_and_set(planned):
    p = Probe(planned).start()
    r = [p.vr[f"r{i}"] for i in range(20)]
    assert p.fmu.getReal(r[:2]) == [0.0, 1.0]
    p.fmu.setReal(r[:1], [5.0])
    p.fmu.setReal(r[:1], [6.0])
    assert p.fmu.getReal(r[:2]) == [6.0, 1.0]
    assert p.fmu.getReal(r[1:2]) == [1.0]
    assert _made(p) == [[["reader", r[:2]], ["writer", r[:1]], ["reader", r[1:2]]], 5]
    # Beyond 16 arrays of one kind, the plain path: the same values, no more plans.
    values = [p.fmu.getReal([v])[0] for v in reversed(r)]
    assert values == [float(i) for i in range(19, 0, -1)] + [6.0]
    made, calls = _made(p)
    assert len(made) == 3 + 14 and calls == 5 + 14 + 1  # r1's plan was made already
    # fmi2Reset constructs a new slave: the old one's plans are forgotten, not called.
    p.fmu.reset()
    assert p.fmu.getReal(r[:2]) == [0.0, 1.0]
    assert _made(p) == [[["reader", r[:2]]], 1]
    p.free()


def test_a_slave_whose_plan_fails_is_called_the_plain_way(planned):
    p = Probe(planned).start()
    r19 = p.vr["r19"]
    p.fmu.setReal([r19], [-1.0])  # the first plan, then fails from now on
    p.fmu.setReal([p.vr["r0"], r19], [7.0, -2.0])  # its plan fails: set_real
    assert p.fmu.getReal([p.vr["r0"], r19]) == [7.0, -2.0]
    made, calls = _made(p)
    assert [m[0] for m in made] == ["writer", "writer"] and calls == 1
    assert p.messages(3) == []  # nothing for the host to see
    p.free()


def test_the_layer_compiles_without_warnings(tmp_path):
    """gcc -Wall -Wextra, as build_fmus.py compiles it: no diagnostics at all."""
    from morphsim.paper import load_build_fmus

    build_fmus = load_build_fmus()
    command = build_fmus.compile_command(
        build_fmus._compiler(), tmp_path / "layer.so", build_fmus._libpython()
    )
    done = subprocess.run(command, capture_output=True, text=True)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    symbols = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / "layer.so")],
                             capture_output=True, text=True, check=True).stdout  # fmt: skip
    exported = sorted(line.split()[-1] for line in symbols.splitlines())
    # The 34 functions of FMI 2.0 co-simulation, and nothing else.
    assert len(exported) == 34 and all(name.startswith("fmi2") for name in exported)
