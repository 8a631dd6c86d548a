"""Run metrics of a morphing closed loop, from sampled trajectories (docs/scenarios.md).

Definitions, with samples ``t_k`` at the communication points:

* ``max_abs_dV_mps``, ``max_abs_dH_m``: largest ``|V - V_ref|`` and ``|h - h_ref|`` over the run
  (the commanded airspeed and altitude, V0 = 170.15 m/s and h0 = 9144 m by default);
* ``max_abs_dalpha_deg``: largest ``|alpha - alpha_trim(lambda, xi)|``, the trim scheduled on the
  current shape (the nominal design tables, as the controllers use);
* ``max_abs_dq_degps``: largest ``|q|`` (the trim has q = 0);
* ``settling_time_s``: after the morphing starts, the last time ``|dV| > band_V`` or
  ``|dH| > band_H`` (default bands 0.01 m/s and 0.01 m), measured from the morphing's end; 0 if
  the loop never leaves the bands after the end, and the whole remaining run if it never settles
  (then ``settled`` is false); ``final_abs_dV_mps`` and ``final_abs_dH_m``, the deviations at
  the last sample, tell a steady offset (a law without integral action) from a loop still moving;
* ``control_effort``: ``int ((de - de_trim) / 25 deg)^2 + ((dT - dT_trim) / 100 %)^2 dt``;
* ``chattering_index``: total variation of the elevator command, ``sum |de_{k+1} - de_k|`` (deg);
* ``saturation_time_s``: time with either command at a limit (within 1e-9).

For each commanded channel (``V_ref_mps``, ``h_ref_m``; :func:`command_metrics`), the
step-response figures of its largest step or ramp, from its start to the channel's next command
or the run's end, with python-control's ``step_info`` definitions
(:func:`morphsim.control.reference.step_response`; a ramp settles from its end; the band 2 % of
the step or 0.05 m and 0.01 m/s, whichever is larger): ``h_rise_time_s``,
``h_overshoot_pct``, ``h_settling_time_s``, ``h_steady_state_error_m``, ``h_settled``, and
``V_...`` alike (``V_steady_state_error_mps``), with the step itself (``h_command_step_m``,
``V_command_step_mps``) and the cross-coupling: the largest ``|dV|`` during the h command
(``h_cross_max_abs_dV_mps``) and ``|dH|`` during the V command (``V_cross_max_abs_dH_m``). A
channel with no command has none of these keys. A response that never settles has its window's
remaining time as settling time and ``*_settled`` false.

A run that completes but leaves the flight envelope, ``max_abs_dV_mps`` above 50 m/s or
``max_abs_dalpha_deg`` above 30 deg (:data:`DEPARTURE_LIMITS`), has *departed*: loss of control,
not a result to rank (:func:`departure`).
"""

from __future__ import annotations

import math

import numpy as np

from morphsim.control.reference import CHANNELS, Commands, step_response
from morphsim.errors import InputError

__all__ = [
    "COMMANDED",
    "COMMAND_BAND_FLOORS",
    "COMMAND_LIMITS",
    "COMMAND_METRIC_KEYS",
    "DEPARTURE_LIMITS",
    "METRIC_KEYS",
    "command_metrics",
    "command_verdicts",
    "cross_key",
    "departure",
    "run_metrics",
    "unsettled_commands",
]

METRIC_KEYS = (
    "max_abs_dV_mps",
    "max_abs_dH_m",
    "max_abs_dalpha_deg",
    "max_abs_dq_degps",
    "settling_time_s",
    "control_effort",
    "chattering_index",
    "saturation_time_s",
)

#: Settling bands on |dV| (m/s) and |dH| (m).
BAND_V_MPS, BAND_H_M = 0.01, 0.01

#: Bounds beyond which a completed run counts as a departure (loss of control): 30 % of V0 and
#: an angle-of-attack excursion past any stall angle of the vehicle.
DEPARTURE_LIMITS = {"max_abs_dV_mps": 50.0, "max_abs_dalpha_deg": 30.0}


#: Each commanded channel's metric keys: channel -> (their prefix, the unit as the keys spell
#: it, the unit as text writes it).
COMMANDED = {"V_ref_mps": ("V", "mps", "m/s"), "h_ref_m": ("h", "m", "m")}
COMMAND_BAND_FLOORS = {"V_ref_mps": 0.01, "h_ref_m": 0.05}
#: Every key :func:`command_metrics` may give (a channel's only where it is commanded).
COMMAND_METRIC_KEYS = tuple(
    f"{p}_{k}"
    for p, u, other in (("h", "m", "dV_mps"), ("V", "mps", "dH_m"))
    for k in (f"command_step_{u}", "rise_time_s", "overshoot_pct", "settling_time_s",
              f"steady_state_error_{u}", "settled", f"cross_max_abs_{other}")
)  # fmt: skip
#: What a law with integral action must meet on a commanded step: overshoot (% of the step),
#: steady-state error (fraction of the step) and, for the altitude, settling time (s).
COMMAND_LIMITS = {"overshoot_pct": 10.0, "steady_state_error_fraction": 0.01,
                  "h_settling_time_s": 20.0}  # fmt: skip


def command_metrics(times, V_mps, h_m, commands: Commands) -> dict:
    """The step-response figures of each channel ``commands`` commands (module docstring)."""
    t = np.asarray(times, float)
    flown = {"V_ref_mps": np.asarray(V_mps, float), "h_ref_m": np.asarray(h_m, float)}
    refs = dict(zip(CHANNELS, commands(t), strict=True))
    out: dict = {}
    for name in CHANNELS:
        channel = commands.channel(name)
        largest = None if channel is None else channel.largest_command()
        if largest is None:
            continue
        (start, end, a, b), nxt = largest
        p, unit, _ = COMMANDED[name]
        window = (t >= start - 1e-9) & (t <= nxt + 1e-9)
        f = step_response(t[window], flown[name][window], start, end, a, b,
                          COMMAND_BAND_FLOORS[name])  # fmt: skip
        last = float(t[window][-1])
        settled = math.isfinite(f["settling_time_s"])
        out[f"{p}_command_step_{unit}"] = b - a
        out[f"{p}_rise_time_s"] = f["rise_time_s"] if math.isfinite(f["rise_time_s"]) else (
            last - start)  # fmt: skip
        out[f"{p}_overshoot_pct"] = f["overshoot_pct"]
        out[f"{p}_settling_time_s"] = f["settling_time_s"] if settled else last - end
        out[f"{p}_steady_state_error_{unit}"] = f["steady_state_error"]
        out[f"{p}_settled"] = settled
        other = _other(name)
        cross = np.abs(flown[other][window] - np.broadcast_to(refs[other], t.shape)[window])
        out[cross_key(name)] = float(cross.max())
    return out


def _other(name: str) -> str:
    """The other commanded channel."""
    return CHANNELS[1 - CHANNELS.index(name)]


def cross_key(name: str) -> str:
    """The cross-coupling key of channel ``name``: the other channel's largest deviation
    during its command (``h_cross_max_abs_dV_mps``)."""
    q, other_unit, _ = COMMANDED[_other(name)]
    return f"{COMMANDED[name][0]}_cross_max_abs_d{q.upper()}_{other_unit}"


def unsettled_commands(metrics: dict) -> str | None:
    """Why a commanded run did not settle to its command by the end of its window, or None."""
    late = [
        f"{name}: its step of {metrics[f'{p}_command_step_{u}']:+.4g} {text} "
        "is still outside its band at the window's end"
        for name, (p, u, text) in COMMANDED.items()
        if metrics.get(f"{p}_settled") is False
    ]
    return f"did not settle to the command: {', '.join(late)}" if late else None


def command_verdicts(metrics: dict) -> list[str]:
    """What a law with integral action misses of :data:`COMMAND_LIMITS` on a commanded run's
    channels (empty: all met; a channel not commanded is not judged)."""
    misses = []
    for p, unit, _ in COMMANDED.values():
        if f"{p}_command_step_{unit}" not in metrics:
            continue
        step = abs(metrics[f"{p}_command_step_{unit}"])
        over, sse = metrics[f"{p}_overshoot_pct"], metrics[f"{p}_steady_state_error_{unit}"]
        if over > COMMAND_LIMITS["overshoot_pct"]:
            misses.append(f"{p}_overshoot_pct = {over:.3g} > {COMMAND_LIMITS['overshoot_pct']:g}")
        if sse > COMMAND_LIMITS["steady_state_error_fraction"] * step:
            misses.append(f"{p}_steady_state_error_{unit} = {sse:.3g} > 1 % of the step")
        if not metrics[f"{p}_settled"]:
            misses.append(f"{p} did not settle")
        if p == "h" and metrics["h_settling_time_s"] > COMMAND_LIMITS["h_settling_time_s"]:
            misses.append(f"h_settling_time_s = {metrics['h_settling_time_s']:.3g} > "
                          f"{COMMAND_LIMITS['h_settling_time_s']:g}")  # fmt: skip
    return misses


def departure(metrics: dict) -> str | None:
    """Why a completed run counts as departed (see :data:`DEPARTURE_LIMITS`), or None."""
    over = [
        f"{k} = {metrics[k]:.4g} > {limit:g}"
        for k, limit in DEPARTURE_LIMITS.items()
        if metrics[k] > limit
    ]
    return f"departed from the flight envelope: {', '.join(over)}" if over else None


def run_metrics(
    times,
    V_mps,
    h_m,
    alpha_deg,
    q_degps,
    elevator_deg,
    throttle_pct,
    alpha_trim_deg,
    elevator_trim_deg,
    throttle_trim_pct,
    *,
    V_ref_mps,
    h_ref_m,
    morph_start_s: float,
    morph_end_s: float,
    elevator_limits_deg=(-25.0, 25.0),
    throttle_limits_pct=(0.0, 100.0),
    band_V_mps: float = BAND_V_MPS,
    band_h_m: float = BAND_H_M,
) -> dict:
    """The metrics of one run (all arrays of the same length, sampled at ``times``; the
    commands ``V_ref_mps`` and ``h_ref_m`` are such arrays or constants)."""
    t = np.asarray(times, float)
    if t.size < 2:
        raise InputError(f"a run needs at least 2 samples to be measured; got {t.size}")
    flown = (V_mps, h_m, alpha_deg, q_degps, elevator_deg, throttle_pct)
    trims = (alpha_trim_deg, elevator_trim_deg, throttle_trim_pct)
    arrays = [np.asarray(a, float) for a in (*flown, *trims)]
    for a in arrays:
        if a.shape != t.shape:
            raise InputError(f"every series must have the shape of times {t.shape}; got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InputError("a series has non-finite samples; the run did not complete cleanly")
    V, h, alpha, q, de, dT, a_trim, de_trim, dT_trim = arrays
    dV, dH = V - V_ref_mps, h - h_ref_m
    dt = np.diff(t)
    outside = (np.abs(dV) > band_V_mps) | (np.abs(dH) > band_h_m)
    after = t >= morph_start_s
    late = np.flatnonzero(outside & after)
    settled = not (late.size and late[-1] == t.size - 1)
    settling = float(max(0.0, t[late[-1]] - morph_end_s)) if late.size else 0.0
    effort = ((de - de_trim) / 25.0) ** 2 + ((dT - dT_trim) / 100.0) ** 2
    (e_lo, e_hi), (t_lo, t_hi) = elevator_limits_deg, throttle_limits_pct
    saturated = (
        (de <= e_lo + 1e-9) | (de >= e_hi - 1e-9) | (dT <= t_lo + 1e-9) | (dT >= t_hi - 1e-9)
    )[:-1]
    return {
        "max_abs_dV_mps": float(np.abs(dV).max()),
        "max_abs_dH_m": float(np.abs(dH).max()),
        "max_abs_dalpha_deg": float(np.abs(alpha - a_trim).max()),
        "max_abs_dq_degps": float(np.abs(q).max()),
        "settling_time_s": settling,
        "settled": bool(settled),
        "final_abs_dV_mps": float(abs(dV[-1])),
        "final_abs_dH_m": float(abs(dH[-1])),
        "control_effort": float(np.sum(0.5 * (effort[1:] + effort[:-1]) * dt)),
        "chattering_index": float(np.abs(np.diff(de)).sum()),
        "saturation_time_s": float(dt[saturated].sum()),
    }
