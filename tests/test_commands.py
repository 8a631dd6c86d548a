"""Reference commands end to end: the shaper and its feedforward, the laws flying each kind of
command, the scenario schema, the metrics relative to the command, the ReferenceCommand FMU
and a command reaching the controller through an exported SSP."""

from __future__ import annotations

import copy
import json
import math
import re
import zipfile

import numpy as np
import pytest

from morphsim.analysis.metrics import command_metrics, command_verdicts
from morphsim.control.closed_loop import run_closed_loop
from morphsim.control.command import ShapedLaw, feedforward
from morphsim.control.data import ControllerData
from morphsim.control.reference import (
    Commands,
    channel_from_parameters,
    channel_from_table,
    channel_parameters,
    parameter_names,
)
from morphsim.control.registry import make_law
from morphsim.control.schedule import MorphingSchedule
from morphsim.control.transition import (
    LONGEST_S,
    PEAK_ACCELERATION,
    PEAK_RATE,
    SHORTEST_S,
    transition,
    transition_time,
)
from morphsim.errors import InputError
from morphsim.scenario import ScenarioError, export_ssp, parse_scenario

V0, H0 = 170.15, 9144.0
LEVEL = MorphingSchedule(100.0, 10.0, (0.0, 0.8), (1.0, 0.0))  # no morph within the runs


@pytest.fixture(scope="module")
def data(design_dir) -> ControllerData:
    return ControllerData.from_controller_artefact(design_dir[1])


def _channel(**table):
    return channel_from_table("test", table)


# The shaper -------------------------------------------------------------------------------------
def test_a_transition_leaves_the_current_state_and_arrives_at_rest():
    plan = transition(3.0, 10.0, 2.0, -0.5, 60.0, 8.0)
    assert plan.at(3.0) == pytest.approx((10.0, 2.0, -0.5, plan.at(3.0)[3]))
    assert plan.at(11.0) == (60.0, 0.0, 0.0, 0.0) and plan.at(100.0) == (60.0, 0.0, 0.0, 0.0)
    end = plan.at(11.0 - 1e-9)
    assert end[0] == pytest.approx(60.0) and abs(end[1]) < 1e-7 and abs(end[2]) < 1e-6
    t = np.linspace(3.0, 11.0, 2001)  # the derivatives are the position's
    p = np.array([plan.at(x) for x in t])
    for k in range(3):  # central differences, inside
        np.testing.assert_allclose(np.gradient(p[:, k], t)[1:-1], p[1:-1, k + 1], atol=1e-3)
    rest = transition(0.0, 0.0, 0.0, 0.0, 1.0, 1.0)  # the normalized quintic's peaks
    q = np.array([rest.at(x) for x in np.linspace(0.0, 1.0, 100001)])
    assert np.abs(q[:, 2]).max() == pytest.approx(PEAK_ACCELERATION, rel=1e-6)
    assert q[:, 1].max() == pytest.approx(PEAK_RATE, rel=1e-6)
    with pytest.raises(InputError, match=r"duration_s = 0\.0 must be > 0"):
        transition(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def test_a_transition_takes_longer_only_where_the_limit_or_the_margins_need_it():
    free = ((0.01, (0.4, 0.4)),)
    T = transition_time(50.0, 2.9, 0.5, free)  # the acceleration limit alone
    assert PEAK_ACCELERATION * 50.0 / T**2 == pytest.approx(2.9)
    # 0.2 rad of elevator per m/s^2 with 0.1 rad of room: 0.25 m/s^2 allowed at half of it.
    T = transition_time(50.0, 2.9, 0.5, ((0.2, (0.1, 0.3)),))
    assert PEAK_ACCELERATION * 50.0 / T**2 == pytest.approx(0.25)
    # A speed change: the quintic's rate is its acceleration, one way (12 % of throttle down).
    T = transition_time(-5.0, 1.0, 0.5, ((40.0, (12.0, 12.0)),), acceleration_power=1)
    assert PEAK_RATE * 5.0 / T == pytest.approx(0.5 * 12.0 / 40.0)
    assert transition_time(50.0, 2.9, 0.5, ((0.2, (0.0, 0.3)),)) == LONGEST_S  # no room
    assert transition_time(1e-3, 2.9, 0.5, free) == SHORTEST_S


def test_the_shaped_laws_feedforward_keeps_to_its_share_of_the_margins(params, data):
    """Where the elevator moves the flight path little, a 50 m climb takes longer, and its
    feedforward asks for no more than half the elevator's room at the trim."""
    law = ShapedLaw(make_law("hinf", data), params=params)
    for shape in ((1.0, 0.0), (0.7, 0.2)):
        sched = law.schedule(*shape)
        T = law._duration(1, 50.0, sched)
        plan = transition(0.0, H0, 0.0, 0.0, H0 + 50.0, T)
        worst = max(
            abs(feedforward(sched.A, sched.B, (V0, 0, 0, 0), (H0, 0.0, plan.at(t)[2], 0.0),
                            V0, H0)[1][0])
            for t in np.linspace(0.0, T, 401)
        )  # fmt: skip
        e = sched.rows["u_trim"][0]
        room = min(e - data.elevator_limits_rad[0], data.elevator_limits_rad[1] - e)
        assert worst <= 0.5 * room * (1 + 1e-6)
        limited = math.sqrt(PEAK_ACCELERATION * 50.0 / law.limits_mps2[1])
        assert T == pytest.approx(limited) or worst == pytest.approx(0.5 * room, rel=1e-2)
        assert (T > 1.2 * limited) == (shape == (0.7, 0.2))


def test_the_feedforward_solves_the_model_rows_it_names(data):
    sched = make_law("hinf", data).schedule(0.4, 0.5)
    A, B = sched.A, sched.B
    V, h = (V0 + 2.0, 0.3, 0.01, 0.0), (H0 + 20.0, 4.0, 0.5, -0.1)
    x, u = feedforward(A, B, V, h, V0, H0)
    xdot = A[:5, :5] @ np.array(x) + B[:5] @ np.array(u)
    q_rate = (h[3] * V[0] - h[1] * V[2]) / V[0] ** 2 - 2 * x[2] * V[1] / V[0]
    np.testing.assert_allclose(xdot[[0, 1, 2, 4]], [V[1], 0.0, q_rate, h[1]], atol=1e-9)
    assert x[2] == pytest.approx((h[2] * V[0] - h[1] * V[1]) / V[0] ** 2)
    assert feedforward(A, B, (V0, 0, 0, 0), (H0, 0, 0, 0), V0, H0) == ((0.0,) * 5, (0.0, 0.0))


@pytest.mark.parametrize("law", ["aismc", "smc", "hinf"])
def test_a_law_at_rest_flies_bit_for_bit_as_without_shaping(params, data, law):
    morph = MorphingSchedule(0.5, 1.0, (0.0, 0.8), (0.3, 0.6))
    plain = run_closed_loop(params, make_law(law, data), morph, 2.0, 0.002, data=data)
    shaped = run_closed_loop(params, ShapedLaw(make_law(law, data), params=params), morph, 2.0,
                             0.002, data=data)  # fmt: skip
    assert np.array_equal(plain.states, shaped.states)
    assert np.array_equal(plain.controls, shaped.controls)


STEP_H = {"kind": "step", "time_s": 1.0, "from": H0, "to": H0 + 20.0}
KINDS = {
    "step": (None, STEP_H),
    "ramp": (None, {"kind": "ramp", "start_time_s": 1.0, "end_time_s": 5.0, "from": H0,
                    "to": H0 + 20.0}),
    "table": (None, {"kind": "table", "times_s": [0.0, 1.0, 3.0, 6.0],
                     "values": [H0, H0, H0 + 8.0, H0 + 20.0]}),
    "speed": ({"kind": "step", "time_s": 1.0, "from": V0, "to": V0 + 3.0}, None),
    "constant": ({"kind": "constant", "value": V0 + 1.0},
                 {"kind": "constant", "value": H0 + 5.0}),
}  # fmt: skip


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("law", ["aismc", "hinf"])
def test_each_kind_of_command_is_followed_without_overshoot(params, data, law, kind):
    """The shaped laws follow every kind of command to within 1 % without a 10 % overshoot. A
    constant away from the operating point is shaped from where the aircraft starts, as a
    step at the first sample would be."""
    V, h = (None if t is None else _channel(**t) for t in KINDS[kind])
    commands = Commands(data.V0_mps, data.h0_m, V, h)
    law_ = ShapedLaw(make_law(law, data), params=params)
    run = run_closed_loop(params, law_, LEVEL, 30.0, 0.002, data=data, commands=commands)
    refs = run.references
    np.testing.assert_array_equal(refs, np.array([commands(t) for t in run.times]))
    if kind == "constant":  # no step to measure: the approach to the constants
        assert law_.moving
        dV, dh = run.states[:, 0] - (V0 + 1.0), run.states[:, 4] - (H0 + 5.0)
        assert abs(dV[-1]) < 0.01 and abs(dh[-1]) < 0.05
        assert dV.max() < 0.1 * 1.0 and dh.max() < 0.1 * 5.0  # no overshoot beyond 10 %
        return
    m = command_metrics(run.times, run.states[:, 0], run.states[:, 4], commands)
    assert law_.moving and command_verdicts(m) == [], m
    p = "V" if V is not None else "h"
    assert m[f"{p}_settled"] and m[f"{p}_overshoot_pct"] < 10.0
    absent = "h" if p == "V" else "V"
    assert not [k for k in m if k.startswith(f"{absent}_")]  # no command, no keys


def test_the_shaped_law_rolls_back_to_a_saved_state(params, data):
    law = ShapedLaw(make_law("aismc", data), params=params)
    commands = Commands(V0, H0, None, _channel(**STEP_H))
    y = [V0, 0.05, 0.0, 0.05, H0]
    for k in range(800):
        law.step(k * 0.002, 0.002, y, 0.0, 0.8, *commands(k * 0.002))
    saved = copy.deepcopy(law.get_state())
    first = law.evaluate(1.6, 0.002, y, 0.0, 0.8, *commands(1.6))
    law.commit(first)
    law.step(1.602, 0.002, y, 0.0, 0.8, *commands(1.602))
    law.set_state(saved)
    again = law.evaluate(1.6, 0.002, y, 0.0, 0.8, *commands(1.6))
    assert (again.elevator_rad, again.throttle_pct) == (first.elevator_rad, first.throttle_pct)


def test_a_command_that_turns_non_finite_is_named(params, data):
    law = ShapedLaw(make_law("hinf", data))
    law.step(0.0, 0.002, [V0, 0.05, 0.0, 0.05, H0], 0.0, 0.8, V0, H0)
    with pytest.raises(InputError, match=r"command h_ref_m = nan is outside \[-1000, 30000\]"):
        law.evaluate(0.002, 0.002, [V0, 0.05, 0.0, 0.05, H0], 0.0, 0.8, V0, math.nan)


# Metrics ----------------------------------------------------------------------------------------
def test_the_channel_metrics_describe_its_largest_command_until_the_next():
    """Two steps: the figures are the larger one's, over its window up to the next command;
    the cross-coupling is the other channel's largest deviation in that window."""
    import control

    h = _channel(kind="table", times_s=[0.0, 5.0, 5.001, 30.0, 30.001, 40.0],
                 values=[H0, H0, H0 + 50.0, H0 + 50.0, H0 + 60.0, H0 + 60.0])  # fmt: skip
    commands = Commands(V0, H0, None, h)
    assert h.largest_command() == ((5.0, 5.001, H0, H0 + 50.0), 30.0)
    t = np.linspace(0.0, 40.0, 8001)
    sys = control.tf([0.64], [1.0, 0.8 * 0.6, 0.64])
    after = t >= 5.0
    _, unit_after = control.step_response(sys, t[after] - 5.0)
    unit = np.zeros_like(t)
    unit[after] = unit_after
    y = H0 + 50.0 * unit
    V = V0 + 0.3 * np.sin(t)
    m = command_metrics(t, V, y, commands)
    inside = (t >= 5.0) & (t <= 30.0)
    ref = control.step_info(50.0 * unit[inside], t[inside] - 5.0, yfinal=50.0)
    assert m["h_overshoot_pct"] == pytest.approx(ref["Overshoot"], rel=1e-9)
    assert m["h_rise_time_s"] == pytest.approx(ref["RiseTime"], abs=1e-9)
    assert m["h_cross_max_abs_dV_mps"] == pytest.approx(0.3 * np.abs(np.sin(t[inside])).max())
    assert m["h_command_step_m"] == 50.0 and "V_command_step_mps" not in m


# The scenario schema ----------------------------------------------------------------------------
BASE = {"system": {"controllers": ["aismc"]}, "experiment": {"stop_time_s": 30.0}}


def _scenario(**extra):
    data = json.loads(json.dumps(BASE))
    for key, value in extra.items():
        if key == "variations":
            data["variations"] = value
        else:
            data["system"][key] = value
    return parse_scenario(data)


def test_a_variations_channel_replaces_the_bases_whole():
    s = _scenario(
        reference={"h_ref_m": STEP_H, "V_ref_mps": {"kind": "constant", "value": V0}},
        variations=[{"name": "base"},
                    {"name": "ramp", "reference": {"h_ref_m": KINDS["ramp"][1]}}],
    )  # fmt: skip
    base, ramp = (r.parameters["reference"] for r in s.runs())
    assert base["h_ref_kind"] == "step" and ramp["h_ref_kind"] == "ramp"
    assert "h_ref_step_time_s" not in ramp  # whole: nothing of the base's step is left
    assert ramp["V_ref_kind"] == "constant"
    cmd = s.runs()[1].commands(V0, H0)
    assert cmd(3.0) == (V0, H0 + 10.0)
    assert _scenario().runs()[0].parameters.keys() == {"schedule", "aircraft", "controller"}


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"reference": {"h_ref": STEP_H}}, "system.reference.h_ref is not a commanded channel "
         "(did you mean 'h_ref_m'?)"),
        ({"reference": {"h_ref_m": {"kind": "sine"}}}, "kind = 'sine' is not one of"),
        ({"reference": {"h_ref_m": {"kind": "table", "times_s": [0.0, 2.0, 1.0],
                                    "values": [1.0, 2.0, 3.0]}}},
         "times_s[2] = 1.0 is not after 2.0"),
        ({"reference": {"h_ref_m": {"kind": "step", "time_s": math.nan, "from": H0, "to": H0}}},
         "time_s = nan must be a finite number"),
        ({"reference": {"h_ref_m": {"kind": "table", "times_s": list(range(17)),
                                    "values": [H0] * 17}}}, "exceeds the FMU's 16 slots"),
        ({"controller": {"h_ref_m": 9154.0}}, "system.controller.h_ref_m is a command, not a "
         "controller parameter: set it in [system.reference]"),
        ({"variations": [{"name": "v", "controller": {"V_ref_mps": 175.0}}]},
         "variations[0].controller.V_ref_mps is a command"),
        ({"reference": {"h_ref_m": STEP_H}, "controller": {"mode": "preview"}},
         "mode = preview does not follow a reference command"),
    ],
)  # fmt: skip
def test_bad_commands_give_one_line_errors(extra, message):
    with pytest.raises(ScenarioError) as info:
        _scenario(**extra)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_the_fmu_parameters_carry_every_kind_back():
    for t in (STEP_H, KINDS["ramp"][1], KINDS["table"][1], {"kind": "constant", "value": H0}):
        c = _channel(**t)
        p = channel_parameters("h_ref_m", c)
        assert set(p) <= {n for names in parameter_names("h_ref_m").values() for n in names}
        assert channel_from_parameters("h_ref_m", c.kind, p) == c


# The FMU ----------------------------------------------------------------------------------------
def test_the_reference_fmu_outputs_each_kind(fmu_dir):
    from fmpy import simulate_fmu

    fmu = str(fmu_dir / "ReferenceCommand.fmu")
    start = {"h_ref_kind": 2, "h_ref_step_time_s": 1.0, "h_ref_to_m": H0 + 50.0,
             "V_ref_kind": 4, "V_ref_table_points": 3, "V_ref_table_time_2_s": 2.0,
             "V_ref_table_time_3_s": 4.0, "V_ref_table_value_2_mps": V0 + 4.0}  # fmt: skip
    out = simulate_fmu(fmu, stop_time=5.0, output_interval=0.5, start_values=start)
    t = out["time"]
    np.testing.assert_allclose(out["h_ref_m"], np.where(t >= 1.0, H0 + 50.0, H0))
    np.testing.assert_allclose(out["V_ref_mps"], V0 + np.interp(t, [0, 2, 4], [0, 4, 0]))
    ramp = simulate_fmu(fmu, stop_time=4.0, output_interval=1.0, start_values={
        "h_ref_kind_name": "ramp", "h_ref_ramp_start_time_s": 1.0, "h_ref_ramp_end_time_s": 3.0,
        "h_ref_to_m": H0 + 10.0})  # fmt: skip
    np.testing.assert_allclose(ramp["h_ref_m"], [H0, H0, H0 + 5, H0 + 10, H0 + 10])


def test_the_reference_fmu_refuses_a_bad_table_naming_it(fmu_dir):
    """Its doStep is discarded from the first (the run ends there), and the log names the
    table's parameter and the time that does not increase, in one line."""
    from fmpy import simulate_fmu

    logged = []

    def logger(*args):
        message = args[-1]
        logged.append(message.decode() if isinstance(message, bytes) else str(message))

    try:
        out = simulate_fmu(str(fmu_dir / "ReferenceCommand.fmu"), stop_time=1.0, logger=logger,
                           start_values={"h_ref_kind": 4, "h_ref_table_points": 3,
                                         "h_ref_table_time_3_s": 0.5})  # fmt: skip
    except Exception:  # fmpy raises on the discarded step, or ends the run
        out = None
    assert out is None or out["time"][-1] < 1.0
    hits = [m for m in logged if "h_ref_table_points and its slots" in m]
    assert hits and "times_s[2] = 0.5 is not after 1.0" in hits[0] and "\n" not in hits[0]


# Through an exported SSP ------------------------------------------------------------------------
def test_a_command_reaches_the_controller_through_an_exported_ssp(fmu_dir, tmp_path):
    """The ReferenceCommand FMU is in the archive only where a run commands something, wired
    to the controller's input; co-simulated by the master, the aircraft climbs to it."""
    from morphsim.cosim.execution import run as cosim_run

    data = {"system": {"controllers": ["hinf"],
                       "schedule": {"start_time_s": 20.0, "duration_s": 1.0, "to": [0.1, 0.8]}},
            "experiment": {"stop_time_s": 21.0},
            "variations": [{"name": "level"},
                           {"name": "climb", "reference": {"h_ref_m": STEP_H}}]}  # fmt: skip
    pairs = export_ssp(parse_scenario(data), fmu_dir, tmp_path)
    ssd = {}
    for run, path in pairs:
        with zipfile.ZipFile(path) as z:
            ssd[run.variation] = z.read("SystemStructure.ssd").decode()
            names = z.namelist()
        assert ("resources/ReferenceCommand.fmu" in names) == (run.variation == "climb")
    assert "reference" not in ssd["level"]
    assert re.search(
        r'startElement="reference" startConnector="h_ref_m"\s+'
        r'endElement="controller" endConnector="h_ref_m"',
        ssd["climb"],
    )
    assert "V_ref_mps" not in ssd["climb"].split("<ssd:Connections>")[1]  # not commanded
    result = cosim_run(str(pairs[1][1]))
    assert result.status == "ok", result.error
    h, ref = result.column("aircraft.h_m"), result.column("reference.h_ref_m")
    assert ref[0] == H0 and ref[-1] == H0 + 20.0
    assert abs(h[-1] - (H0 + 20.0)) < 0.4 and h.max() < H0 + 22.0


# Sweeps -----------------------------------------------------------------------------------------
def _sweep(**extra):
    from morphsim.sweep.spec import parse_sweep

    data = {"controllers": ["hinf"], "experiment": {"stop_time_s": 14.0},
            "schedule": {"start_time_s": 12.0, "duration_s": 2.0, "to": [0.1, 0.8]},
            "sampling": {"method": "grid"}, **extra}  # fmt: skip
    return parse_sweep(data)


def test_a_sweeps_command_axes_become_the_reference_fmus_parameters():
    spec = _sweep(axes={"h_step_m": {"values": [10.0, -20.0]},
                        "command_time_s": {"values": [1.0]}})  # fmt: skip
    assert spec.commanded
    first, second = (spec.run_parameters(s)["reference"] for s in spec.draw())
    assert first == {"h_ref_kind": "step", "h_ref_step_time_s": 1.0, "h_ref_from_m": H0,
                     "h_ref_to_m": H0 + 10.0}  # fmt: skip
    assert second["h_ref_to_m"] == H0 - 20.0
    ramp = _sweep(reference={"h_ref_m": KINDS["ramp"][1]}, axes={"h_step_m": {"values": [30.0]},
                  "command_time_s": {"values": [2.0]}})  # fmt: skip
    p = ramp.run_parameters(ramp.draw()[0])["reference"]
    assert (p["h_ref_ramp_start_time_s"], p["h_ref_ramp_end_time_s"]) == (2.0, 6.0)
    assert p["h_ref_to_m"] == H0 + 30.0
    assert "reference" not in _sweep(axes={"delta_CL": {"values": [0.1]}}).run_parameters(
        _sweep(axes={"delta_CL": {"values": [0.1]}}).draw()[0])  # fmt: skip


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"axes": {"command_time_s": {"values": [1.0]}}}, "axes.command_time_s times a command"),
        ({"reference": {"h_ref_m": {"kind": "constant", "value": H0}},
          "axes": {"h_step_m": {"values": [5.0]}}}, "must then be a step or a ramp, not a"),
        ({"mode": "preview", "axes": {"h_step_m": {"values": [5.0]}}},
         "the preview mode does not follow a reference command"),
        ({"axes": {"h_step_m": {"values": [900.0]}}}, "must lie in [-500, 500]"),
        ({"reference": {"h_ref": STEP_H}}, "reference.h_ref is not a commanded channel"),
    ],
)  # fmt: skip
def test_bad_command_sweeps_give_one_line_errors(extra, message):
    from morphsim.sweep.spec import SweepError

    with pytest.raises(SweepError) as info:
        _sweep(**extra)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_commanded_sample_holds_relative_to_its_command():
    from morphsim.sweep.summary import holds

    row = {"status": "ok", "max_abs_dV_mps": "0.2", "max_abs_dH_m": "50.0",
           "h_command_step_m": "50.0", "h_rise_time_s": "5.0", "h_overshoot_pct": "0.5",
           "h_settling_time_s": "9.0",
           "h_steady_state_error_m": "0.01", "h_settled": "True",
           "h_cross_max_abs_dV_mps": "0.2", "V_settled": ""}  # fmt: skip
    assert holds(row)  # |dH| 50 m is the step itself, not a deviation
    assert not holds({**row, "h_overshoot_pct": "12.0"})
    assert not holds({**row, "h_settled": "False"})
    assert not holds({**row, "max_abs_dV_mps": "1.5"})  # the other channel keeps its bound
    assert not holds({**row, "h_settled": "", "max_abs_dH_m": "50.0"})  # uncommanded: |dH|


def test_a_commanded_sweep_runs_on_the_fmu_engine_and_says_so(fmu_dir, tmp_path):
    from morphsim.sweep.runner import read_table, run_sweep

    said = []
    spec = _sweep(axes={"h_step_m": {"values": [10.0]}, "command_time_s": {"values": [1.0]}})
    summary = run_sweep(spec, fmu_dir, tmp_path / "out", workers=1, engine="batch",
                        progress=lambda label, *rest: said.append(label))  # fmt: skip
    assert summary["engine"] == "fmu" and summary["ran"] == 1 and summary["failed"] == 0
    assert any("the batch engine flies no reference command" in s for s in said)
    (row,) = read_table(tmp_path / "out" / "results.csv")
    assert row["status"] == "ok" and row["h_settled"] == "True", row
    assert float(row["h_step_m"]) == 10.0 == float(row["h_command_step_m"])
    assert float(row["h_overshoot_pct"]) < 10.0


@pytest.mark.parametrize("law", ["aismc", "hinf"])
def test_shaping_leaves_the_laws_response_to_a_disturbance_its_own(params, data, law):
    """A disturbance (a 1 m/s gust at the start) flown during a commanded climb moves the
    aircraft as it moves the law at rest: the two loops' differences agree, the feedback being
    the law's own about the moving reference."""
    commands = Commands(
        V0, H0, None, _channel(kind="step", time_s=0.5, **{"from": H0, "to": H0 + 20.0})
    )
    gust = [1.0, 0.0, 0.0, 0.0, 0.0]

    def run(shaped: bool, deviation):
        flown = ShapedLaw(make_law(law, data), params=params) if shaped else make_law(law, data)
        return run_closed_loop(params, flown, LEVEL, 12.0, 0.002, data=data,
                               initial_deviation=deviation,
                               commands=commands if shaped else None).states  # fmt: skip

    at_rest = run(False, gust) - run(False, None)
    climbing = run(True, gust) - run(True, None)
    peak = np.abs(at_rest[:, 0]).max()
    assert peak > 0.5
    np.testing.assert_allclose(climbing[:, 0], at_rest[:, 0], atol=0.05 * peak)


def test_the_physical_limit_refuses_a_commanded_run_in_one_line():
    from morphsim.bounds import bound_jobs

    scenario = _scenario(reference={"h_ref_m": STEP_H})
    with pytest.raises(InputError, match=r"1 runs \(aismc-nominal\) command a reference") as info:
        bound_jobs(scenario)
    assert "\n" not in str(info.value)


def test_a_step_at_the_first_sample_is_shaped_from_where_the_aircraft_is(params, data):
    """A command that already differs from the operating point at the first sample (a step
    at t = 0) is a transition from the measured state, not a 50 m error at once."""
    commands = Commands(
        V0, H0, None, _channel(kind="step", time_s=0.0, **{"from": H0, "to": H0 + 50.0})
    )
    run = run_closed_loop(params, ShapedLaw(make_law("aismc", data), params=params), LEVEL,
                          20.0, 0.002, data=data, commands=commands)  # fmt: skip
    m = command_metrics(run.times, run.states[:, 0], run.states[:, 4], commands)
    assert m["h_settled"] and m["h_overshoot_pct"] < 1.0 and command_verdicts(m) == []


def test_the_transition_is_longest_on_the_singular_curve(data):
    """Where the feedforward's model is singular, the climb is not costed as free."""
    law = ShapedLaw(make_law("hinf", data))
    sched = law.schedule(0.5, 0.4)
    singular = copy.copy(sched)
    singular.B = sched.B.copy()
    singular.B[:, 0] = 0.0  # no elevator: the quasi-static problem is singular
    assert law._duration(1, 50.0, singular) == LONGEST_S


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"reference": {"h_ref_m": {"kind": "step", "time_s": 31.0, "from": H0, "to": H0 + 9}}},
         "system.reference.h_ref_m: a command at 31 s starts after the run's end"),
        ({"reference": {"V_ref_mps": {"kind": "constant", "value": 0.0}}},
         "system.reference.V_ref_mps: the value 0.0 is outside [1, 1000]"),
    ],
)  # fmt: skip
def test_a_command_outside_the_run_or_the_range_is_refused(extra, message):
    with pytest.raises(ScenarioError) as info:
        _scenario(**extra)
    assert message in str(info.value)


def test_a_sweep_timing_a_table_leaves_it_and_times_the_step():
    table = {"kind": "table", "times_s": [0.0, 4.0, 8.0], "values": [V0, V0 + 4.0, V0]}
    axes = {"h_step_m": {"values": [10.0]}, "command_time_s": {"values": [3.0]}}
    spec = _sweep(reference={"V_ref_mps": table}, axes=axes)
    p = spec.run_parameters(spec.draw()[0])["reference"]
    assert p["V_ref_kind"] == "table" and p["V_ref_table_value_2_mps"] == V0 + 4.0
    assert p["h_ref_step_time_s"] == 3.0
    from morphsim.sweep.spec import SweepError

    with pytest.raises(SweepError, match="reaches 40 s, not before the run's end"):
        _sweep(axes={"h_step_m": {"values": [10.0]}, "command_time_s": {"values": [40.0]}})
