"""The generic master on every FMI 2.0 type it exchanges, on an FMU's request to end, and on stop
times that are not a multiple of the step; with FMUs built here (pythonfmu, and a C-ABI FMU
compiled from tests/c_fmu/typed.c), checked against closed forms and fmpy's simulate_fmu."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy import simulate_fmu

from fmu_helpers import build_python_fmu, c_fmu, compile_c_fmu
from morphsim.cosim import CosimInputError, load, run
from morphsim.cosim.ssp import Component, Connection, write_ssp
from morphsim.runner import write_run

SOURCE = textwrap.dedent('''
    class PySource(Fmi2Slave):
        """n = 10 + steps taken, b = (n even), s = "p<n>", r = n / 2."""
        description = "typed source"
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.n, self.b, self.s, self.r = 10, True, "p10", 5.0
            out, disc = Fmi2Causality.output, Fmi2Variability.discrete
            exact = Fmi2Initial.exact
            self.register_variable(Integer("n", causality=out, variability=disc, initial=exact))
            self.register_variable(Boolean("b", causality=out, variability=disc, initial=exact))
            self.register_variable(String("s", causality=out, variability=disc, initial=exact))
            self.register_variable(Real("r", causality=out, initial=exact))
        def do_step(self, t, h):
            self.n += 1
            self.b, self.s, self.r = self.n % 2 == 0, f"p{self.n}", self.n / 2
            return True
''')

SINK = textwrap.dedent('''
    class PySink(Fmi2Slave):
        """n_out = n_in + 1, b_out = not b_in, s_out = s_in + "?", r_out = 2 r_in (feedthrough)."""
        description = "typed sink"
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.n_in, self.b_in, self.s_in, self.r_in = 0, False, "", 0.0
            inp, out, disc = Fmi2Causality.input, Fmi2Causality.output, Fmi2Variability.discrete
            calc = Fmi2Initial.calculated
            self.register_variable(Integer("n_in", causality=inp, variability=disc, start=0))
            self.register_variable(Boolean("b_in", causality=inp, variability=disc, start=False))
            self.register_variable(String("s_in", causality=inp, variability=disc, start=""))
            self.register_variable(Real("r_in", causality=inp, start=0.0))
            self.register_variable(Integer("n_out", causality=out, variability=disc, initial=calc,
                                           getter=lambda: self.n_in + 1))
            self.register_variable(Boolean("b_out", causality=out, variability=disc,
                                           initial=calc, getter=lambda: not self.b_in))
            self.register_variable(String("s_out", causality=out, variability=disc,
                                          initial=calc, getter=lambda: self.s_in + "?"))
            self.register_variable(Real("r_out", causality=out, initial=calc,
                                        getter=lambda: 2.0 * self.r_in))
        def do_step(self, t, h):
            return True
''')


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("typed")
    library = compile_c_fmu(out)
    return {
        "source": build_python_fmu(out, "mtest_source", SOURCE, feedthrough=False),
        "sink": build_python_fmu(out, "mtest_sink", SINK, feedthrough=True),
        "c": c_fmu(library, out, "ctyped"),
        "c_enum": c_fmu(library, out, "cenum", n_in_type="Enumeration"),
        "c_m": c_fmu(library, out, "cmeters", y_unit="m"),
        "c_s": c_fmu(library, out, "cseconds", u_unit="s"),
    }


def _links(source: str, target: str, pairs) -> list[Connection]:
    return [Connection(source, a, target, b) for a, b in pairs]


TYPED_TO_SINK = (("n", "n_in"), ("b", "b_in"), ("s", "s_in"), ("r", "r_in"))
TYPED_TO_C = (("n", "n_in"), ("b", "b_in"), ("s", "s_in"), ("r", "u"))


def _system(tmp_path, name, comps, conns, stop=1.0, step=0.1):
    return write_ssp(tmp_path / f"{name}.ssp", name, comps, conns, 0.0, stop, step)


def _points(result, names):
    return {n: result.values[:, result.columns.index(n)] for n in names}


def test_an_integer_boolean_string_and_real_chain_between_pythonfmu_fmus(fmus, tmp_path):
    comps = [Component("src", fmus["source"]), Component("sink", fmus["sink"])]
    ssp = _system(tmp_path, "py_chain", comps, _links("src", "sink", TYPED_TO_SINK))
    result = run(ssp, out=tmp_path / "py_chain.csv")
    assert result.status == "ok"
    k = np.arange(11)
    n = 10 + k  # the source after k steps; the sink reads it in the same exchange
    got = _points(result, ["sink.n_out", "sink.b_out", "sink.r_out", "src.n", "src.b"])
    np.testing.assert_array_equal(got["sink.n_out"], n + 1)
    np.testing.assert_array_equal(got["sink.b_out"], n % 2 != 0)
    np.testing.assert_array_equal(got["sink.r_out"], n.astype(float))
    assert result.types[result.columns.index("sink.n_out")] == "Integer"
    assert result.types[result.columns.index("sink.b_out")] == "Boolean"
    texts = [dict(zip(result.text_columns, row, strict=True)) for row in result.texts]
    assert [r["sink.s_out"] for r in texts] == [f"p{v}?" for v in n]
    assert [r["src.s"] for r in texts] == [f"p{v}" for v in n]
    # The CSV writes Integer and Boolean outputs as integers, String outputs as text.
    rows = list(csv.DictReader((tmp_path / "py_chain.csv").open()))
    assert [int(r["sink.n_out"]) for r in rows] == list(n + 1)
    assert [r["sink.b_out"] for r in rows] == [str(int(v % 2 != 0)) for v in n]
    assert [r["sink.s_out"] for r in rows] == [f"p{v}?" for v in n]
    # The npz table keeps the String outputs in arrays of their own.
    with np.load(write_run(result, tmp_path / "py_chain", "npz")) as z:
        texts = z["texts"][:, list(z["text_columns"]).index("sink.s_out")]
        assert list(texts) == [f"p{v}?" for v in n]


def _mixed(fmus, tmp_path, stop=1.0, limit=0, name="mixed"):
    comps = [Component("src", fmus["source"]), Component("c", fmus["c"], {"limit": limit})]
    return _system(tmp_path, name, comps, _links("src", "c", TYPED_TO_C), stop=stop)


def test_a_mixed_system_of_a_c_abi_fmu_and_a_pythonfmu_fmu(fmus, tmp_path):
    result = run(_mixed(fmus, tmp_path))
    assert result.status == "ok"
    k = np.arange(11)
    n = 10 + k
    got = _points(result, ["c.n_twice", "c.b_not", "c.y", "c.count", "c.odd"])
    np.testing.assert_array_equal(got["c.n_twice"], 2 * n)
    np.testing.assert_array_equal(got["c.b_not"], n % 2 != 0)
    np.testing.assert_array_equal(got["c.y"], 3.0 * n / 2)  # gain 3 times r = n / 2
    np.testing.assert_array_equal(got["c.count"], k)
    np.testing.assert_array_equal(got["c.odd"], k % 2)
    texts = [dict(zip(result.text_columns, row, strict=True)) for row in result.texts]
    assert [r["c.s_echo"] for r in texts] == [f"p{v}!" for v in n]
    assert [r["c.label"] for r in texts] == [f"c{v}" for v in k]


def test_morphsim_cosim_of_a_typed_chain_gives_the_hand_computed_values(fmus, tmp_path):
    ssp = _mixed(fmus, tmp_path, name="cli_chain")
    out = tmp_path / "cli.csv"
    proc = subprocess.run(
        [sys.executable, "-m", "morphsim", "cosim", str(ssp), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(out.open()))
    # By hand: after k steps the source holds n = 10 + k, so c.n_twice = 20 + 2k, c.y =
    # 3 (10 + k) / 2, c.b_not = (n odd), c.s_echo = "p<n>!", c.count = k.
    expected = [
        {"time": 0.1 * k, "c.n_twice": 20 + 2 * k, "c.y": 1.5 * (10 + k), "c.b_not": k % 2,
         "c.s_echo": f"p{10 + k}!", "c.count": k}
        for k in range(11)
    ]  # fmt: skip
    for row, want in zip(rows, expected, strict=True):
        assert float(row["time"]) == pytest.approx(want["time"], abs=1e-12)
        assert int(row["c.n_twice"]) == want["c.n_twice"]
        assert float(row["c.y"]) == want["c.y"]
        assert int(row["c.b_not"]) == want["c.b_not"]
        assert row["c.s_echo"] == want["c.s_echo"]
        assert int(row["c.count"]) == want["c.count"]


def test_a_terminate_request_is_a_normal_end_as_in_fmpy(fmus, tmp_path):
    """The C FMU asks to end after 5 steps, half way through the sixth (t = 0.55 s)."""
    comps = [Component("c", fmus["c"], {"limit": 5, "u": 2.0})]
    ssp = _system(tmp_path, "ends", comps, [], stop=1.0)
    result = run(ssp, out=tmp_path / "ends.csv")
    assert result.status == "terminated" and result.error is None
    meta = json.loads((tmp_path / "ends.json").read_text())
    assert meta["status"] == "terminated"
    assert (meta["terminated_by"], meta["terminated_at"]) == ("c", pytest.approx(0.55))
    ref = simulate_fmu(str(fmus["c"]), stop_time=1.0, output_interval=0.1,
                       start_values={"limit": 5, "u": 2.0}, output=["count", "y"])  # fmt: skip
    np.testing.assert_allclose(result.times, ref["time"], rtol=0, atol=1e-12)
    got = _points(result, ["c.count", "c.y"])
    np.testing.assert_array_equal(got["c.count"], ref["count"])
    np.testing.assert_array_equal(got["c.y"], ref["y"])


def test_the_last_partial_step_is_recorded_at_the_stop_time(fmus, tmp_path):
    comps = [Component("c", fmus["c"], {"u": 2.0})]
    result = run(_system(tmp_path, "partial", comps, [], stop=1.05))
    ref = simulate_fmu(str(fmus["c"]), stop_time=1.05, output_interval=0.1,
                       start_values={"u": 2.0}, output=["count"])  # fmt: skip
    assert result.status == "ok" and result.times[-1] == 1.05
    np.testing.assert_allclose(result.times, ref["time"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(result.values[:, result.columns.index("c.count")], ref["count"])


@pytest.mark.parametrize(
    "target, pairs, message",
    [
        (
            "c",
            (("n", "u"),),
            r"src\.n -> tgt\.u: the output is of type Integer, the input of "
            r"type Real",
        ),
        ("c_enum", (("n", "n_in"),), r"output is of type Integer, the input of type Enumeration"),
    ],
)
def test_a_type_the_master_cannot_carry_is_refused_at_load(fmus, tmp_path, target, pairs,
                                                          message):  # fmt: skip
    comps = [Component("src", fmus["source"]), Component("tgt", fmus[target])]
    ssp = _system(tmp_path, f"bad_{target}", comps, _links("src", "tgt", pairs))
    with pytest.raises(CosimInputError, match=message):
        load(ssp)


def test_an_enumeration_connection_is_refused_at_load(fmus, tmp_path):
    comps = [Component("a", fmus["c_enum"]), Component("b", fmus["c_enum"])]
    ssp = _system(tmp_path, "enums", comps, [Connection("a", "n_twice", "b", "n_in")])
    with pytest.raises(CosimInputError, match=r"a\.n_twice -> b\.n_in is of type Enumeration"):
        load(ssp)


def test_units_must_agree_unless_a_linear_transformation_joins_them(fmus, tmp_path):
    comps = [Component("a", fmus["c_m"], {"u": 2.0}), Component("b", fmus["c_s"])]
    plain = _system(tmp_path, "units", comps, [Connection("a", "y", "b", "u")])
    with pytest.raises(CosimInputError, match=r"a\.y -> b\.u joins unit 'm' to unit 's'"):
        load(plain)
    scaled = _system(tmp_path, "scaled", comps, [Connection("a", "y", "b", "u", 2.0, 1.0)])
    result = run(scaled)
    # a.y = 3 * 2 = 6; b.u = 2 * 6 + 1 = 13; b.y = 3 * 13.
    np.testing.assert_array_equal(result.values[:, result.columns.index("b.y")], 39.0)
    integer = [Connection("src", "n", "c", "n_in", 2.0, 0.0)]
    bad = _system(tmp_path, "int_scaled", [Component("src", fmus["source"]),
                                           Component("c", fmus["c"])], integer)  # fmt: skip
    with pytest.raises(CosimInputError, match=r"LinearTransformation but is of type Integer"):
        load(bad)


def test_parameter_bindings_of_every_type(fmus, tmp_path):
    """Integer, Boolean, String and Real values from the SSP's parameter set (.ssv)."""
    values = {"limit": 3, "gain": 0.5, "u": 4.0, "b_in": True, "s_in": "hello", "n_in": 7}
    result = run(_system(tmp_path, "bindings", [Component("c", fmus["c"], values)], []))
    got = _points(result, ["c.y", "c.b_not", "c.n_twice"])
    np.testing.assert_array_equal(got["c.y"], 2.0)  # gain 0.5 times u = 4
    np.testing.assert_array_equal(got["c.b_not"], 0)
    np.testing.assert_array_equal(got["c.n_twice"], 14)
    assert {row[result.text_columns.index("c.s_echo")] for row in result.texts} == {"hello!"}
    assert result.status == "terminated"
    assert result.metadata["terminated_at"] == pytest.approx(0.35)


def test_an_enumeration_output_is_recorded_as_its_item_value(fmus, tmp_path):
    comps = [Component("e", fmus["c_enum"], {"n_in": 1})]  # item "b": n_twice is item "c", 2
    result = run(_system(tmp_path, "enum_out", comps, []), out=tmp_path / "enum.csv")
    column = result.columns.index("e.n_twice")
    assert result.types[column] == "Enumeration"
    np.testing.assert_array_equal(result.values[:, column], 2)
    rows = list(csv.DictReader((tmp_path / "enum.csv").open()))
    assert {r["e.n_twice"] for r in rows} == {"2"}
