"""The lean exchange: as few FMI calls as the dependency order allows, the record copied from
what the exchange fetched, and the FMU adapter's get/set plans; each checked bit for bit against
a straightforward loop of fmpy calls, one per connection, with the record read afterwards."""

from __future__ import annotations

import importlib.util
import math
import sys
import textwrap
import zipfile
from collections import Counter
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from pythonfmu import Fmi2Slave, Integer
from pythonfmu.enums import Fmi2Causality, Fmi2Status

from fmu_helpers import build_python_fmu
from morphsim.cosim import CosimInputError, load, simulate
from morphsim.cosim import exchange as exchange_module
from morphsim.cosim.algorithms import dependency_order, gauss_seidel_steps
from morphsim.cosim.exchange import Get, Put
from morphsim.cosim.ssp import Component, Connection, write_ssp
from morphsim.cosim.system import Connection as Resolved
from morphsim.cosim.system import Slave, System

ROOT = Path(__file__).resolve().parents[1]

MIXED = textwrap.dedent('''
    class Mixed(Fmi2Slave):
        """x' = (a - b) / 4 held over a step, ya = 2 a + x, yb = b - 3, yn = 2 n_in, k steps."""
        description = "mixed feedthrough"
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.a, self.b, self.n_in, self.x, self.k = 0.0, 0.0, 0, 1.0, 0
            inp, out = Fmi2Causality.input, Fmi2Causality.output
            disc, exact, calc = Fmi2Variability.discrete, Fmi2Initial.exact, Fmi2Initial.calculated
            self.register_variable(Real("a", causality=inp, start=0.0))
            self.register_variable(Real("b", causality=inp, start=0.0))
            self.register_variable(Integer("n_in", causality=inp, variability=disc, start=0))
            self.register_variable(Real("x", causality=out, initial=exact))
            self.register_variable(Real("ya", causality=out, initial=calc,
                                        getter=lambda: 2.0 * self.a + self.x))
            self.register_variable(Real("yb", causality=out, initial=calc,
                                        getter=lambda: self.b - 3.0))
            self.register_variable(Integer("yn", causality=out, variability=disc, initial=calc,
                                           getter=lambda: 2 * self.n_in))
            self.register_variable(Integer("k", causality=out, variability=disc, initial=exact))
        def do_step(self, t, h):
            self.x += h * (self.a - self.b) / 4
            self.k += 1
            return True
''')

#: Each output of Mixed and the inputs it depends on directly.
MIXED_DEPENDS = {"x": [], "ya": ["a"], "yb": ["b"], "yn": ["n_in"], "k": []}


def _declare(fmu: Path, depends: dict[str, list[str]]) -> Path:
    """``fmu`` with its outputs' dependencies rewritten to ``depends`` (pythonfmu declares all
    or none)."""
    with zipfile.ZipFile(fmu) as z:
        members = {info: z.read(info.filename) for info in z.infolist()}
    for info in members:
        if info.filename == "modelDescription.xml":
            root = ET.fromstring(members[info])
            variables = root.find("ModelVariables").findall("ScalarVariable")
            index = {sv.get("name"): i for i, sv in enumerate(variables, start=1)}
            names = {i: n for n, i in index.items()}
            for unknown in root.find("ModelStructure").find("Outputs").findall("Unknown"):
                deps = depends[names[int(unknown.get("index"))]]
                unknown.set("dependencies", " ".join(str(index[d]) for d in deps))
                if deps:
                    unknown.set("dependenciesKind", " ".join("dependent" for _ in deps))
                else:
                    unknown.attrib.pop("dependenciesKind", None)
            members[info] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w") as z:
        for info, data in members.items():
            z.writestr(info, data)
    return fmu


@pytest.fixture(scope="module")
def mixed_fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp("lean")
    return _declare(build_python_fmu(out, "mtest_mixed", MIXED), MIXED_DEPENDS)


def _mixed_system(fmu: Path, tmp_path: Path) -> Path:
    """Three Mixed instances: a feedback through a feedthrough, self-connections (one with a
    LinearTransformation) and Integer connections, so that P, Q and R each need two Real gets
    in Gauss-Seidel order (an output read before an input of its own is set, another after)."""
    comps = [Component(n, fmu) for n in ("P", "Q", "R")]
    conns = [
        Connection("P", "x", "Q", "a"),
        Connection("Q", "ya", "P", "b"),
        Connection("P", "yb", "R", "a"),
        Connection("R", "ya", "R", "b"),
        Connection("Q", "x", "Q", "b", 2.0, 1.0),
        Connection("P", "k", "Q", "n_in"),
        Connection("Q", "yn", "R", "n_in"),
    ]
    return write_ssp(tmp_path / "mixed.ssp", "mixed", comps, conns, 0.0, 1.0, 0.1)


# The reference: one fmpy get/set per connection, every output read after the exchange ---------
_GET = {"Real": "getReal", "Integer": "getInteger", "Boolean": "getBoolean"}
_SET = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean"}


def _reference(system: System, t_end: float, h: float, algorithm: str) -> np.ndarray:
    """The run as the master defines it, in the plainest way."""

    def move(c, value):
        if (c.factor, c.offset) != (1.0, 0.0):
            value = c.factor * value + c.offset
        getattr(system.slaves[c.target].fmu, _SET[c.type])([c.target_vr], [value])

    def read(c):
        return getattr(system.slaves[c.source].fmu, _GET[c.type])([c.source_vr])[0]

    def exchange():
        if algorithm == "jacobi":
            values = [read(c) for c in system.connections]
            for c, v in zip(system.connections, values, strict=True):
                move(c, v)
        else:
            for c in dependency_order(system):
                move(c, read(c))

    def record() -> list[float]:
        row = []
        for s in system.slaves:
            for kind in ("Real", "Integer", "Boolean", "Enumeration"):
                names = [o for o in s.outputs if s.types[o] == kind]
                if names:
                    get = getattr(s.fmu, _GET.get(kind, "getInteger"))
                    row += get([s.vr[o] for o in names])
        return row

    for s in system.slaves:
        s.fmu.setupExperiment(startTime=0.0, stopTime=t_end)
        s.fmu.enterInitializationMode()
    exchange()
    for s in system.slaves:
        s.fmu.exitInitializationMode()
    n = math.ceil(t_end / h - 1e-9)
    rows, t = [], 0.0
    for k in range(n + 1):
        exchange()
        rows.append(record())
        if k < n:
            dt = min(h, t_end - t)  # the times simulate takes: the last step ends at t_end
            for s in system.slaves:
                s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt)
            t = (k + 1) * h if k + 1 < n else t + dt
    return np.array(rows, dtype=float)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def _counting(monkeypatch) -> Counter:
    """Counts every call the exchange makes, per (instance, FMI function)."""
    calls: Counter = Counter()
    original = exchange_module.c_function

    def counted(fmu, name):
        function = original(fmu, name)

        def call(*args):
            calls[fmu.instanceName, name] += 1
            return function(*args)

        return call

    monkeypatch.setattr(exchange_module, "c_function", counted)
    return calls


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_the_lean_exchange_and_record_equal_a_call_per_connection(mixed_fmu, tmp_path,
                                                                  algorithm):  # fmt: skip
    ssp = _mixed_system(mixed_fmu, tmp_path)
    system = load(ssp)
    try:
        reference = _reference(system, 1.0, 0.1, algorithm)
    finally:
        system.close()
    system = load(ssp)
    try:
        result = simulate(system, step=0.1, algorithm=algorithm)
    finally:
        system.close()
    assert result.status == "ok"
    assert _same_bits(result.values, reference)
    # The feedback made it through: R.yb = R.b - 3 = R.ya - 3, Q.b = 2 Q.x + 1 (transformed).
    if algorithm == "gauss-seidel":
        col = result.columns.index
        np.testing.assert_array_equal(result.values[:, col("R.yb")],
                                      result.values[:, col("R.ya")] - 3.0)  # fmt: skip
        np.testing.assert_array_equal(result.values[:, col("Q.yb")],
                                      2.0 * result.values[:, col("Q.x")] + 1.0 - 3.0)  # fmt: skip


def test_gauss_seidel_makes_the_fewest_calls_and_the_recorder_none(mixed_fmu, tmp_path,
                                                                   monkeypatch):  # fmt: skip
    calls = _counting(monkeypatch)
    fmpy_calls: Counter = Counter()
    from fmpy.fmi2 import _FMU2

    for name in ("getReal", "setReal", "getInteger", "setInteger"):
        original = getattr(_FMU2, name)

        def wrapped(self, *args, _name=name, _original=original):
            fmpy_calls[_name] += 1
            return _original(self, *args)

        monkeypatch.setattr(_FMU2, name, wrapped)
    system = load(_mixed_system(mixed_fmu, tmp_path))
    try:
        fmpy_calls.clear()  # the parameter bindings at load
        result = simulate(system, step=0.1)
    finally:
        system.close()
    assert result.status == "ok" and not fmpy_calls  # nothing through fmpy's wrappers
    exchanges = len(result.times) + 1  # one during initialization
    per_exchange = {key: n / exchanges for key, n in calls.items()}
    # P reads x (for Q.a) before its input b is set from Q.ya, and yb after: two Real gets;
    # Q reads x before its input b is set from it (a self-connection), ya and yb after; R reads
    # ya before its input b is set from it, yb after. Each Integer get and every set is single.
    assert per_exchange == {
        ("P", "fmi2GetReal"): 2, ("Q", "fmi2GetReal"): 2, ("R", "fmi2GetReal"): 2,
        ("P", "fmi2GetInteger"): 1, ("Q", "fmi2GetInteger"): 1, ("R", "fmi2GetInteger"): 1,
        ("P", "fmi2SetReal"): 1, ("Q", "fmi2SetReal"): 1, ("R", "fmi2SetReal"): 2,
        ("Q", "fmi2SetInteger"): 1, ("R", "fmi2SetInteger"): 1,
    }  # fmt: skip


def _fake(outputs: dict[str, dict[str, list[str]]], links: list[tuple[str, str, str, str]]):
    """A System without FMUs: per slave, each output's direct dependencies; connections as
    (source, output, target, input)."""
    names = list(outputs)
    slaves = []
    for name in names:
        inputs = sorted({i for deps in outputs[name].values() for i in deps} |
                        {b for _, _, t, b in links if t == name})  # fmt: skip
        variables = [*outputs[name], *inputs]
        slaves.append(Slave(name, None, None, {v: k for k, v in enumerate(variables)},
                            list(outputs[name]), inputs, outputs[name],
                            types=dict.fromkeys(variables, "Real")))  # fmt: skip
    index = {name: k for k, name in enumerate(names)}
    conns = [
        Resolved(index[a], a, slaves[index[a]].vr[o], o, index[t], t, slaves[index[t]].vr[i], i)
        for a, o, t, i in links
    ]
    return System("fake", slaves, conns, 0.0, None, "", "")


def _gets_per_slave(system: System, record: bool = False) -> dict[str, int]:
    steps = gauss_seidel_steps(system, dependency_order(system), record)
    return dict(Counter(system.slaves[s.slave].name for s in steps if isinstance(s, Get)))


def test_outputs_are_read_together_when_no_dependency_forbids_it():
    """C.o1 needs A.a (level 1), C.o2 needs B.b, which needs A.a too (level 2): C.o1 feeds
    nothing, so it waits for C.o2 and C is read once (for the record); A and B once each."""
    system = _fake(
        {"A": {"a": []}, "B": {"b": ["j"]}, "C": {"o1": ["i1"], "o2": ["i2"]}},
        [("A", "a", "C", "i1"), ("A", "a", "B", "j"), ("B", "b", "C", "i2")],
    )
    assert _gets_per_slave(system, record=True) == {"A": 1, "B": 1, "C": 1}
    steps = gauss_seidel_steps(system, dependency_order(system), record=True)
    puts = [(system.slaves[s.slave].name, {str(c) for c in s.connections})
            for s in steps if isinstance(s, Put)]  # fmt: skip
    # One set into C with both inputs, after B is read; B's input before B is read.
    assert puts == [("B", {"A.a -> B.j"}), ("C", {"A.a -> C.i1", "B.b -> C.i2"})]


def test_a_self_connection_without_feedthrough_is_one_get_and_a_set_last():
    system = _fake({"S": {"y": [], "z": []}}, [("S", "y", "S", "u")])
    steps = gauss_seidel_steps(system, dependency_order(system), record=True)
    assert [type(s).__name__ for s in steps] == ["Get", "Put"]
    assert steps[0].outputs == ["y", "z"]


def test_a_recorded_output_is_read_after_the_inputs_it_depends_on():
    """S.w (recorded only) depends on S.u, which S.y feeds: S.w is read after that set."""
    system = _fake({"S": {"y": [], "w": ["u"]}}, [("S", "y", "S", "u")])
    steps = gauss_seidel_steps(system, dependency_order(system), record=True)
    assert [(type(s).__name__, getattr(s, "outputs", None)) for s in steps] == [
        ("Get", ["y"]), ("Put", None), ("Get", ["w"])
    ]  # fmt: skip
    assert _gets_per_slave(system, record=False) == {"S": 1}


def test_an_algebraic_loop_is_still_refused():
    system = _fake({"A": {"y": ["u"]}, "B": {"z": ["v"]}},
                   [("A", "y", "B", "v"), ("B", "z", "A", "u")])  # fmt: skip
    with pytest.raises(CosimInputError, match="algebraic loop through"):
        dependency_order(system)


# Case 1 through the FMUs, against the plain loop and pythonfmu's own get/set ------------------
def test_case1_is_bit_identical_to_a_call_per_connection_with_pythonfmus_get_set(
    fmu_dir, tmp_path, monkeypatch
):
    """10.2 s of case 1 with AISMC (into the morph): the lean master and adapter against one
    fmpy call per connection, every output read again after the exchange and pythonfmu's
    per-variable Fmi2Slave.get_real/set_real in the FMUs; and one get per FMU, one set per
    destination at each point."""
    from morphsim.scenario import export_ssp, load_scenario

    case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
    ssp = dict((r.controller, p) for r, p in export_ssp(case1, fmu_dir, tmp_path))["aismc"]
    calls = _counting(monkeypatch)
    system = load(ssp)
    try:
        result = simulate(system, stop_time=10.2, step=0.002)
    finally:
        system.close()
    assert result.status == "ok"
    exchanges = len(result.times) + 1
    assert {key: n / exchanges for key, n in calls.items()} == {
        ("schedule", "fmi2GetReal"): 1, ("aircraft", "fmi2GetReal"): 1,
        ("controller", "fmi2GetReal"): 1, ("controller", "fmi2SetReal"): 1,
        ("aircraft", "fmi2SetReal"): 1,
    }  # fmt: skip
    # The bundled adapters, back to pythonfmu's loops over the variables.
    system = load(ssp)
    try:
        plain: Counter = Counter()

        def get_real(self, vrs):
            plain["get"] += 1
            return Fmi2Slave.get_real(self, vrs)

        def set_real(self, vrs, values):
            plain["set"] += 1
            return Fmi2Slave.set_real(self, vrs, values)

        # The modules of the instances just loaded (an FMU's modules are imported afresh).
        adapters = [m.MorphsimSlave for n, m in sys.modules.items() if n.endswith(".fmu_common")]
        for adapter in adapters:
            monkeypatch.setattr(adapter, "get_real", get_real)
            monkeypatch.setattr(adapter, "set_real", set_real)
            # no plans for the binary to call: it falls back to get_real and set_real
            monkeypatch.delattr(adapter, "real_reader")
            monkeypatch.delattr(adapter, "real_writer")
        reference = _reference(system, 10.2, 0.002, "gauss-seidel")
    finally:
        system.close()
    # 15 connections at each of 5101 points and at initialization, and 3 reads for the record
    assert (plain["get"], plain["set"]) == (5102 * 15 + 5101 * 3, 5102 * 15)
    assert _same_bits(result.values, reference)


def test_a_recorder_of_named_outputs_fetches_only_those_and_records_the_same_values(
    fmu_dir, tmp_path
):
    """A sweep's Recorder(MEASURED_COLUMNS): the exchange then reads no output that nothing
    connects or records (the aircraft's derived outputs, the law's diagnostics), and its
    columns hold the full record's values bit for bit; an unknown name is refused."""
    from morphsim.cosim.algorithms import GaussSeidel
    from morphsim.cosim.observers import Recorder
    from morphsim.runner import MEASURED_COLUMNS
    from morphsim.scenario import export_ssp, load_scenario

    case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
    ssp = dict((r.controller, p) for r, p in export_ssp(case1, fmu_dir, tmp_path))["aismc"]
    system = load(ssp)
    try:
        fetched = {
            f"{system.slaves[step.slave].name}.{o}"
            for step in GaussSeidel(system, record=frozenset(MEASURED_COLUMNS)).steps
            if isinstance(step, Get)
            for o in step.outputs
        }
        assert {"aircraft.mach", "aircraft.load_factor", "controller.s_norm"}.isdisjoint(fetched)
        assert set(MEASURED_COLUMNS) <= fetched
        full = simulate(system, stop_time=10.4, step=0.002)
        system.reset()
        named = simulate(system, stop_time=10.4, step=0.002,
                         observers=[Recorder(MEASURED_COLUMNS)])  # fmt: skip
        assert sorted(named.columns) == sorted(MEASURED_COLUMNS)
        for name in MEASURED_COLUMNS:
            assert _same_bits(named.column(name), full.column(name)), name
        system.reset()
        with pytest.raises(CosimInputError, match=r"\['aircraft.nope'\] are not outputs"):
            simulate(system, stop_time=1.0, step=0.002, observers=[Recorder(["aircraft.nope"])])
    finally:
        system.close()


def test_fmu_instances_in_one_process_share_their_law_schedules(fmu_dir, tmp_path):
    """Each instantiation imports the FMU's code afresh, yet later runs in the process find
    the shapes of the morph earlier ones scheduled (the cache lives in sys, keyed by the
    code's digest), and fly the same. A shape is kept once computed twice: the first run only
    marks its shapes, the second keeps them, the third computes none."""
    from morphsim.scenario import export_ssp, load_scenario

    case1 = load_scenario(ROOT / "scenarios" / "case1.toml")
    ssp = dict((r.controller, p) for r, p in export_ssp(case1, fmu_dir, tmp_path))["aismc"]
    shared = sys.__dict__.setdefault("_morphsim_law_schedules", {})
    shared.clear()  # a cache: emptied, so that what the first run adds is seen
    results, kept = [], []
    for _ in range(3):
        system = load(ssp)
        try:
            results.append(simulate(system, stop_time=10.2, step=0.002))
        finally:
            system.close()
        (entries,) = [v for k, v in shared.items() if k[0] == "AISMCLaw"]  # one configuration
        kept.append(({k for k, v in entries.items() if v is not True}, len(entries)))
    (first, marked), (second, known), (third, _) = kept
    assert not first and marked >= 100  # a lone run stores nothing but its marks
    assert len(second) == known == marked  # the second keeps every shape it computes again
    assert third == second  # the third finds them all
    assert _same_bits(results[0].values, results[1].values)
    assert _same_bits(results[0].values, results[2].values)


# The adapter's plans ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def common():
    """fmus/common.py as the FMUs bundle it (it imports morphsim's core)."""
    spec = importlib.util.spec_from_file_location("lean_fmu_common", ROOT / "fmus" / "common.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _toy(common, block: bool = False):
    class Toy(common.MorphsimSlave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.calls: Counter = Counter()
            self.blocks = 0

            def shared():
                self.calls["shared"] += 1

            v = self.values
            self.real("u", "input", 0.5, "1", "bounded", 0.0, 1.0, on_set=shared)
            self.real("w", "input", 0.0, "1", "unbounded", on_set=shared)
            self.real("p", "parameter", 3.0, "1", "own callback", 1.0, 5.0,
                      on_set=lambda: self.calls.update(["p"]))  # fmt: skip
            self.real("y", "output", None, "1", "u + w", getter=lambda: v["u"] + v["w"])
            self.real("z", "output", None, "1", "1 / (p - 2)", getter=lambda: 1 / (v["p"] - 2))
            self.count = 0
            self.register_variable(Integer("count", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            return not self.discard(current_time)

        def output_block(self, names):
            if not block or names != ("y", "z"):
                return None
            v = self.values

            def both():
                self.blocks += 1
                return [v["u"] + v["w"], 1 / (v["p"] - 2) if v["p"] != 2 else math.nan]

            return both

    slave = Toy(instance_name="toy")
    return slave, {v.name: vr for vr, v in slave.vars.items()}


def _errors(slave) -> list[str]:
    return [m.msg for m in slave.log_queue if m.status == Fmi2Status.error]


@pytest.mark.parametrize("block", [False, True])
def test_get_plan_reads_what_pythonfmu_reads_and_keeps_the_last_valid_value(common, block):
    slave, vr = _toy(common, block)
    outputs = [vr["y"], vr["z"]]
    got = slave.get_real(outputs)
    assert got == Fmi2Slave.get_real(slave, outputs) == [0.5, 1.0]
    assert all(type(x) is float for x in got)
    assert slave.blocks == (1 if block else 0)
    assert slave.get_real([vr["u"], vr["p"]]) == [0.5, 3.0]
    slave.set_real([vr["p"]], [2.0])  # z = 1 / 0 from now on: its last valid value, logged
    assert slave.get_real(outputs) == [0.5, 1.0]
    assert any("output z" in m for m in _errors(slave)) and slave.blocked()
    with pytest.raises(TypeError, match="is not of type Real"):
        slave.get_real([vr["count"]])


def test_set_plan_checks_stores_and_notifies_as_one_by_one_would(common):
    slave, vr = _toy(common)
    slave.changed = False
    slave.set_real([vr["u"], vr["w"], vr["p"]], [0.25, -3.0, 4.0])
    assert (slave.values["u"], slave.values["w"], slave.values["p"]) == (0.25, -3.0, 4.0)
    assert slave.changed and slave.calls == {"shared": 1, "p": 1}  # shared once per call
    # A refused value: logged with its range, not applied; the others are.
    slave.calls.clear()
    slave.set_real([vr["u"], vr["w"]], [1.5, 2.0])
    assert slave.values["u"] == 0.25 and slave.values["w"] == 2.0
    assert any("rejected u = 1.5 is outside [0, 1]; u keeps its last valid value" in m
               for m in _errors(slave))  # fmt: skip
    assert slave.calls == {"shared": 1} and "rejected u = 1.5" in slave.blocked()
    for value, text in ((math.nan, "w = nan must be a finite"), (math.inf, "w = inf must be")):
        slave.set_real([vr["u"], vr["w"]], [0.75, value])
        assert slave.values["w"] == 2.0 and any(text in m for m in _errors(slave))
    slave.set_real([vr["u"], vr["w"]], [1, 1.0])  # an int is checked and stored as a float
    assert type(slave.values["u"]) is float and slave.values["u"] == 1.0
    assert slave.blocked() is None  # valid values cleared every refusal
    with pytest.raises(TypeError):  # an output cannot be set, as in pythonfmu
        slave.set_real([vr["y"]], [1.0])
