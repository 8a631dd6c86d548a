"""A commanded scenario's step responses: the table of each run's figures and their limits
(:data:`~morphsim.analysis.metrics.COMMAND_LIMITS`), and the figure of each commanded channel
against its command, law by law and manoeuvre by manoeuvre."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from morphsim.analysis.figures import save_png, subplots
from morphsim.analysis.metrics import (
    COMMAND_BAND_FLOORS,
    COMMAND_LIMITS,
    COMMANDED,
    command_verdicts,
    cross_key,
)
from morphsim.control.registry import LAWS
from morphsim.reports import table

__all__ = ["FIGURE", "commanded_channel", "step_response_figure", "step_response_lines",
           "step_response_table"]  # fmt: skip

#: The figure's file in a scenario's figures folder.
FIGURE = "step_responses.png"
#: The channels in the order the tables list them: the altitude first.
_ORDER = ("h_ref_m", "V_ref_mps")
#: key prefix -> its channel
_BY_PREFIX = {COMMANDED[name][0]: name for name in _ORDER}


def commanded_channel(metrics: dict | None) -> str | None:
    """``"h"`` or ``"V"``: the channel whose figures a run's metrics hold (the altitude's where
    both are commanded), or None."""
    for p in _BY_PREFIX:
        if metrics and f"{p}_settled" in metrics:
            return p
    return None


def _judged(controller: str) -> bool:
    """Whether the limits apply: a law with integral action (not the conventional SMC)."""
    return LAWS[controller].integral_action if controller in LAWS else True


def step_response_table(records: Sequence[dict]) -> str:
    """One row per commanded channel of each run: its step, rise, overshoot, settling,
    steady-state error, cross-coupling and what it misses of the limits."""
    rows = []
    for r in records:
        m = r.get("metrics") or {}
        for p, name in _BY_PREFIX.items():
            if f"{p}_settled" not in m:
                continue
            _, suffix, unit = COMMANDED[name]
            other_unit = COMMANDED[_BY_PREFIX["V" if p == "h" else "h"]][2]
            if _judged(r["controller"]):
                misses = command_verdicts({k: v for k, v in m.items() if k.startswith(p + "_")})
                verdict = "; ".join(misses) or "meets the limits"
            else:
                verdict = "settles" if m[f"{p}_settled"] else "does not settle"
            rows.append([
                r["name"], r["status"], f"{p} {m[f'{p}_command_step_{suffix}']:+g} {unit}",
                f"{m[f'{p}_rise_time_s']:.2f}", f"{m[f'{p}_overshoot_pct']:.2f}",
                f"{m[f'{p}_settling_time_s']:.2f}",
                f"{m[f'{p}_steady_state_error_{suffix}']:.3g} {unit}",
                f"{m[cross_key(name)]:.3g} {other_unit}", verdict,
            ])  # fmt: skip
    headers = ["run", "status", "command", "rise (s)", "overshoot (%)", "settling (s)",
               "steady-state error", "other channel's largest deviation", "limits"]  # fmt: skip
    return table(headers, rows)


def step_response_lines(records: Sequence[dict], figure: str | None = None) -> list[str]:
    """The Markdown section of a commanded scenario: the limits, the table, the figure."""
    if not any(commanded_channel(r.get("metrics")) for r in records):
        return []
    limits = (
        f"overshoot <= {COMMAND_LIMITS['overshoot_pct']:g} %, steady-state error <= "
        f"{100 * COMMAND_LIMITS['steady_state_error_fraction']:g} % of the step and an "
        f"altitude step settled within {COMMAND_LIMITS['h_settling_time_s']:g} s"
    )
    return [
        "Step-response figures of each commanded channel (python-control's `step_info`",
        "definitions: rise 10-90 %, settling into the band of 2 % of the step or 0.05 m and",
        "0.01 m/s, counted from a ramp's end; docs/scenarios.md). The laws with integral",
        f"action are held to {limits}; the conventional SMC to settling.",
        "",
        step_response_table(records),
        "",
        *([f"![step responses]({figure})", ""] if figure else []),
    ]


def step_response_figure(entries: Sequence[tuple], path: str | Path) -> Path | None:
    """The commanded channel of each run against its command: one column per manoeuvre
    (variation), the commanded channel's change from its initial value above (the command
    dashed, its settling band grey) and the other channel's deviation from its command below.

    ``entries``: ``(record, times, V (m/s), h (m), commands)`` per run (``commands`` a
    :class:`~morphsim.control.reference.Commands`). None when no run is commanded."""
    columns: dict[str, list] = {}
    for entry in entries:
        p = commanded_channel(entry[0].get("metrics"))
        if p is not None:
            columns.setdefault(entry[0]["variation"], []).append((p, *entry))
    if not columns:
        return None
    plt, fig, axes = subplots(2, len(columns), 4.2, 2.6)
    for col, (variation, runs) in enumerate(columns.items()):
        top, bottom = axes[0, col], axes[1, col]
        p = runs[0][0]
        name = _BY_PREFIX[p]
        unit, other_unit = COMMANDED[name][2], COMMANDED[_BY_PREFIX["V" if p == "h" else "h"]][2]
        for k, (_, record, t, V, h, commands) in enumerate(runs):
            V_ref, h_ref = (np.broadcast_to(x, t.shape) for x in commands(t))
            y, ref, other, other_ref = (h, h_ref, V, V_ref) if p == "h" else (V, V_ref, h, h_ref)
            label = LAWS[record["controller"]].display_name
            top.plot(t, y - ref[0], lw=1.1, label=label, color=f"C{k}")
            bottom.plot(t, other - other_ref, lw=1.0, color=f"C{k}")
            if k == 0:
                step = float(ref[-1] - ref[0]) or 1.0
                band = max(0.02 * abs(step), COMMAND_BAND_FLOORS[name])
                top.plot(t, ref - ref[0], "k--", lw=1.0, label="command")
                top.fill_between(t, ref - ref[0] - band, ref - ref[0] + band, color="0.85",
                                 lw=0, zorder=0)  # fmt: skip
        top.set_title(variation, fontsize=9)
        top.set_ylabel(f"{p} - {p}(0) ({unit})")
        bottom.set_ylabel(f"d{'V' if p == 'h' else 'H'} ({other_unit})")
        bottom.set_xlabel("t (s)")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
        if col == 0:
            top.legend(fontsize=7, loc="lower right")
    fig.suptitle("Commanded steps and ramps: the response, the command (dashed) and its 2 % "
                 "band; below, the other channel's deviation", fontsize=9)  # fmt: skip
    return save_png(plt, fig, path)
