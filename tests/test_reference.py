"""Reference command channels: the four kinds, evaluated, and their bad tables named."""

from __future__ import annotations

import re

import numpy as np
import pytest

from morphsim.control.reference import channel_from_table
from morphsim.errors import InputError

WHERE = "[system.reference] h_ref_m"


def test_a_step_jumps_at_its_time_and_holds_either_side():
    c = channel_from_table(WHERE, {"kind": "step", "time_s": 5.0, "from": 9144.0, "to": 9194.0})
    assert [c(t) for t in (0.0, 4.999, 5.0, 100.0)] == [9144.0, 9144.0, 9194.0, 9194.0]
    assert c.initial == 9144.0


def test_a_ramp_is_linear_between_its_ends():
    c = channel_from_table(WHERE, {"kind": "ramp", "start_time_s": 25.0, "end_time_s": 30.0,
                                   "from": 170.15, "to": 175.15})  # fmt: skip
    got = c(np.array([0.0, 25.0, 27.5, 30.0, 40.0]))
    np.testing.assert_allclose(got, [170.15, 170.15, 172.65, 175.15, 175.15], rtol=0, atol=1e-12)


def test_a_table_interpolates_and_holds_outside_and_a_constant_is_constant():
    c = channel_from_table(WHERE, {"kind": "table", "times_s": [1.0, 2.0, 4.0],
                                   "values": [10.0, 20.0, 0.0]})  # fmt: skip
    assert [c(t) for t in (0.0, 1.5, 3.0, 9.0)] == [10.0, 15.0, 10.0, 0.0]
    k = channel_from_table(WHERE, {"kind": "constant", "value": 9144.0})
    assert k(-5.0) == k(7.0) == 9144.0


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"kind": "sine"}, "kind = 'sine' is not one of constant, step, ramp, table"),
        ({"kind": "step", "time_s": 5.0, "to": 1.0}, "a step takes time_s, from, to; missing from"),
        ({"kind": "constant", "value": 1.0, "extra": 2}, "unknown extra"),
        ({"kind": "step", "time_s": float("nan"), "from": 0.0, "to": 1.0}, "time_s = nan"),
        (
            {"kind": "ramp", "start_time_s": 3.0, "end_time_s": 3.0, "from": 0.0, "to": 1.0},
            "end_time_s = 3.0 must be after start_time_s = 3.0",
        ),
        ({"kind": "table", "times_s": [0.0, 1.0], "values": [1.0]}, "two lists of one length"),
        (
            {"kind": "table", "times_s": [0.0, 0.0], "values": [1.0, 2.0]},
            "times_s[1] = 0.0 is not after 0.0",
        ),
        ("9194", "must be a table with a kind"),
    ],
)
def test_bad_tables_are_named_in_one_line(table, message):
    with pytest.raises(InputError, match="^" + re.escape(WHERE)) as info:
        channel_from_table(WHERE, table)
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(("zeta", "step"), [(0.3, 50.0), (0.7, 5.0), (1.2, -20.0)])
def test_the_step_figures_are_python_controls_step_info(zeta, step):
    """Rise time, overshoot and settling time agree with ``control.step_info`` on the response
    relative to the command's start, for under- and overdamped second-order responses and a
    step down; the settling band's floor enters as step_info's threshold."""
    import control

    wn, start, initial = 0.8, 5.0, 9144.0
    sys = control.tf([wn**2], [1.0, 2.0 * zeta * wn, wn**2])
    T = np.linspace(0.0, 40.0, 20001)
    _, unit = control.step_response(sys, T)
    t = np.concatenate([np.linspace(0.0, start, 50, endpoint=False), start + T])
    y = initial + np.concatenate([np.zeros(50), step * unit])
    from morphsim.control.reference import step_response

    floor = 0.05
    ours = step_response(t, y, start, start, initial, initial + step, floor)
    ref = control.step_info(step * unit, T, yfinal=step,
                            SettlingTimeThreshold=max(0.02, floor / abs(step)))  # fmt: skip
    assert ours["rise_time_s"] == pytest.approx(ref["RiseTime"], abs=1e-12)
    assert ours["overshoot_pct"] == pytest.approx(ref["Overshoot"], abs=1e-9)
    assert ours["settling_time_s"] == pytest.approx(ref["SettlingTime"], abs=1e-12)
    assert ours["steady_state_error"] == pytest.approx(abs(y[-1] - initial - step), abs=1e-9)


def test_a_ramp_settles_from_its_end_and_no_step_is_refused():
    from morphsim.control.reference import step_response

    t = np.linspace(0.0, 30.0, 3001)
    y = np.clip((t - 5.0) / 10.0, 0.0, 1.0) * 50.0  # follows a ramp from 5 s to 15 s exactly
    figures = step_response(t, y, 5.0, 15.0, 0.0, 50.0, 0.05)
    assert figures["settling_time_s"] == pytest.approx(0.0, abs=0.02)
    assert figures["overshoot_pct"] == 0.0 and figures["steady_state_error"] == 0.0
    with pytest.raises(InputError, match="is no step"):
        step_response(t, y, 5.0, 15.0, 1.0, 1.0, 0.05)
