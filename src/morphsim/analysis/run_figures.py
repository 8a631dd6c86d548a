"""Figures of a scenario's runs from the runner's CSVs, to set beside the paper's Figs. 6-9.

:func:`scenario_figures` draws into a directory only the figures the runs support and returns
them (and records them in ``figures.json``, :func:`read_figures`) with a title and a caption:

* ``states.png``: dV, dH, alpha and q against time (the paper's Fig. 6 for case 1, Fig. 8 for
  case 2);
* ``controls.png``: elevator and throttle (Fig. 7, Fig. 9);
* ``envelopes.png``: per law, the band (min to max over its runs) of dV and dH and the worst
  |dV|, |dH| on a log axis; only when a law has several runs (a perturbation sweep, Fig. 8).

Every panel shades the morph window. One legend entry per law: a sweep's runs are thin lines
in the law's colour (the nominal plant thick). Runs that failed or left the flight envelope
never share the main axes (their 1e5 m/s would set the limits): the states figure draws them
in a log panel of their own and every caption names them. When one law's peak dwarfs the
others' the states figure adds a zoom row without it, and a row of AISMC - ISMC, which nearly
coincide in case 1.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from morphsim.analysis.figures import captioned_grid, save_png
from morphsim.analysis.metrics import DEPARTURE_LIMITS
from morphsim.control.registry import AISMC, HINF, ISMC, LAWS, SMC
from morphsim.records import value_equality
from morphsim.util import atomic_write

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "FIGURE_FILES",
    "LAW_STYLES",
    "PAPER_FIGURES",
    "ZOOM_RATIO",
    "DrawnFigure",
    "FigureFile",
    "LawStyle",
    "Window",
    "build_figures",
    "morph_window",
    "read_figures",
    "scenario_figures",
]

#: Figure files this module writes; any of them not drawn this time is removed (stale).
FIGURE_FILES = ("states.png", "controls.png", "envelopes.png")
#: A law is left out of the zoom row when its peak exceeds the next law's by this factor.
ZOOM_RATIO = 3.0
#: The paper's figure, and what it shows, for each (figure, case).
_CASE2_LAWS = f"{AISMC.display_name} and {HINF.display_name}"
PAPER_FIGURES = {
    ("states", 1): (
        "Fig. 6",
        "case 1, closed-loop response of the four controllers without perturbation",
    ),
    ("controls", 1): ("Fig. 7", "case 1, outputs of the four controllers without perturbation"),
    ("states", 2): (
        "Fig. 8",
        f"case 2, closed-loop response of {_CASE2_LAWS} with the perturbations of eq. (72)",
    ),
    ("controls", 2): (
        "Fig. 9",
        f"case 2, outputs of {_CASE2_LAWS} with the perturbations of eq. (72)",
    ),
    ("envelopes", 2): (
        "Fig. 8",
        f"case 2, closed-loop response of {_CASE2_LAWS} with the perturbations of eq. (72)",
    ),
}


@dataclass(frozen=True)
class LawStyle:
    """How one control law is drawn: ``label`` is matplotlib text, ``name`` plain text."""

    label: str
    name: str
    color: str
    linestyle: str
    linewidth: float
    zorder: float


def _mathtext(name: str) -> str:
    """A display name as matplotlib text: the H-infinity subscript as the paper sets it."""
    return name.replace("∞", r"$_\infty$")


# AISMC and ISMC nearly coincide in case 1: AISMC wide and solid underneath, ISMC narrow and
# dashed on top, so that both show where they overlap.
_LINES = {
    AISMC.key: ("C0", "-", 2.4, 2.0),
    ISMC.key: ("C1", "--", 1.2, 4.0),
    SMC.key: ("C2", "-.", 1.1, 2.5),
    HINF.key: ("C3", ":", 1.6, 3.0),
}
#: Law key -> how it is drawn, in the registry's order; names from the registry.
LAW_STYLES = {
    key: LawStyle(_mathtext(law.display_name), law.display_name, *_LINES[key])
    for key, law in LAWS.items()
}


class FigureFile(NamedTuple):
    """A figure written by :func:`scenario_figures`."""

    file: str  # the PNG's name, relative to the figures directory
    title: str
    caption: str


class DrawnFigure(NamedTuple):
    """An open figure from :func:`build_figures`; the caller saves or closes ``figure``."""

    file: str
    title: str
    caption: str
    figure: Figure
    axes: dict[str, Axes]  # by the quantity drawn: "dV", "dH", "dV zoom", "dV diverged", ...


@value_equality
@dataclass
class _Run:
    name: str
    law: str
    variation: str
    series: dict[str, np.ndarray] | None
    excluded: str | None  # why the run is kept off the main axes, or None

    @property
    def t(self) -> np.ndarray:
        return self.series["time"]


def _style(law: str) -> LawStyle:
    if law in LAW_STYLES:
        return LAW_STYLES[law]
    return LawStyle(law, law, f"C{4 + sum(map(ord, law)) % 6}", "-", 1.2, 1.5)


def _series(table: Path) -> dict[str, np.ndarray] | None:
    """A run's table (.csv or .npz, :func:`morphsim.run_tables.write_run`) by column, with time."""
    from morphsim.run_tables import RunTable

    if table.suffix == ".csv":
        with open(table) as f:
            f.readline()
            if not f.readline().strip():  # failed before its first communication point
                return None
    t = RunTable(table)
    if not len(t.times):
        return None
    return {"time": t.times, **{name: t.values[:, i] for i, name in enumerate(t.columns)}}


def _excluded(record: dict, s: dict[str, np.ndarray] | None, V_ref: float) -> str | None:
    if record.get("status") != "ok":
        return record.get("error") or str(record.get("status") or "failed")
    if s is None:
        return "no results"
    values = [v for k, v in s.items() if k.startswith("aircraft.")]
    if not all(np.isfinite(v).all() for v in values):
        return "non-finite states"
    # The runner's departure test (DEPARTURE_LIMITS) on the series, for records not from it.
    dV = np.abs(s["aircraft.V_mps"] - V_ref).max()
    dalpha = np.abs(s["aircraft.alpha_deg"] - s["aircraft.alpha_deg"][0]).max()
    if dV > DEPARTURE_LIMITS["max_abs_dV_mps"] or dalpha > DEPARTURE_LIMITS["max_abs_dalpha_deg"]:
        return f"departed from the flight envelope: |dV| {dV:.3g} m/s, |d alpha| {dalpha:.3g} deg"
    return None


def _load(records: list[dict], V_ref: float) -> list[_Run]:
    runs = []
    for r in records:
        csv = r.get("csv")
        s = _series(Path(csv)) if csv and Path(csv).is_file() else None
        runs.append(
            _Run(r["name"], r["controller"], r.get("variation") or "", s, _excluded(r, s, V_ref))
        )
    return runs


def _laws(runs: list[_Run]) -> list[str]:
    order = list(LAWS)
    return sorted(
        {r.law for r in runs},
        key=lambda law: (order.index(law) if law in order else len(order), law),
    )


Window = tuple[float, float]


def morph_window(runs_or_records: list, default: Window | None = None) -> Window | None:
    """``(start, end)`` of the morph, where the schedule's sweep or span ratio moves in the
    first run with results (records or loaded runs), or ``default`` if none shows it."""
    for r in runs_or_records:
        s = r.series if isinstance(r, _Run) else None
        if s is None and isinstance(r, dict) and r.get("csv") and Path(r["csv"]).is_file():
            s = _series(Path(r["csv"]))
        if not s or "schedule.sweep_ratio" not in s:
            continue
        moving = np.zeros(len(s["time"]) - 1, bool)
        for key in ("schedule.sweep_ratio", "schedule.span_ratio"):
            if key in s:
                moving |= np.diff(s[key]) != 0.0
        idx = np.flatnonzero(moving)
        if idx.size:
            return float(s["time"][idx[0]]), float(s["time"][idx[-1] + 1])
    return default


def _paper_case(scenario: str | None, sweep: bool) -> int | None:
    if scenario is None:
        return 2 if sweep else 1
    for case in (1, 2):
        if scenario.startswith(f"case{case}"):
            return case
    return None


def _paper(kind: str, case: int | None) -> tuple[str, str]:
    """(title suffix, caption opening) naming the paper's figure."""
    if (kind, case) not in PAPER_FIGURES:
        return "", ""
    fig, what = PAPER_FIGURES[kind, case]
    return f" (cf. the paper's {fig})", f"Compare with the paper's {fig} ({what}). "


def _shade(ax: Axes, window: tuple[float, float] | None) -> None:
    if window:
        ax.axvspan(*window, color="0.9", lw=0, zorder=0)  # y-transform: never sets y-limits


def _finish(ax: Axes, ylabel: str) -> None:
    ax.set_ylabel(ylabel)
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)


def _plot(ax: Axes, run: _Run, y: np.ndarray, sweep: bool, t: np.ndarray | None = None) -> None:
    st = _style(run.law)
    thin = sweep and run.variation != "nominal"
    ax.plot(
        run.t if t is None else t,
        y,
        color=st.color,
        ls="-" if sweep else st.linestyle,
        lw=0.6 if thin else (1.8 if sweep else st.linewidth),
        alpha=0.55 if thin else 1.0,
        zorder=st.zorder + (0 if thin else 0.5),
    )


def _legend(header: Axes, runs: list[_Run], sweep: bool, styled: bool | None = None) -> None:
    """One entry per law in ``header``; ``styled``: in the law's line style (default: unless
    ``sweep``, whose runs are all solid)."""
    from matplotlib.lines import Line2D

    styled = not sweep if styled is None else styled
    handles = []
    for law in _laws(runs):
        st, n = _style(law), sum(r.law == law for r in runs)
        handles.append(
            Line2D(
                [],
                [],
                color=st.color,
                ls=st.linestyle if styled else "-",
                lw=st.linewidth if styled else 1.8,
                label=f"{st.label} ({n} runs)" if sweep else st.label,
            )
        )
    header.legend(
        handles=handles, loc="center", ncols=max(1, len(handles)), fontsize=9, frameon=False
    )


def _peak(run: _Run, key: str) -> float:
    x = run.series[key]
    return float(np.abs(x - x[0]).max())


def _dwarfing(runs: list[_Run], keys: tuple[str, ...]) -> tuple[set[str], str]:
    """The laws whose peak deviation in any of ``keys`` exceeds the next law's by
    :data:`ZOOM_RATIO`, and a caption phrase saying by how much."""
    out: set[str] = set()
    notes = []
    for key in keys:
        peaks = {law: max(_peak(r, key) for r in runs if r.law == law) for law in _laws(runs)}
        ranked = sorted(peaks.items(), key=lambda kv: -kv[1])
        if len(ranked) < 2:
            continue
        ratios = [a[1] / b[1] if b[1] > 0 else np.inf for a, b in itertools.pairwise(ranked)]
        i = int(np.argmax(ratios))
        if ratios[i] > ZOOM_RATIO:
            out |= {law for law, _ in ranked[: i + 1]}
            notes.append((key, ranked[0], ratios[i]))
    if not notes:
        return out, ""
    key, (_, peak), ratio = max(notes, key=lambda n: n[2])
    unit = "m/s" if "V_mps" in key else ("m" if "h_m" in key else "")
    what = {"aircraft.V_mps": "|dV|", "aircraft.h_m": "|dH|"}.get(key, key)
    return out, f"peak {what} {peak:.3g} {unit}, {ratio:.0f}x the next law's".replace("  ", " ")


def _excluded_note(runs: list[_Run], panel: bool) -> str:
    bad = [r for r in runs if r.excluded]
    if not bad:
        return ""
    departed = [r.name for r in bad if r.excluded.startswith(("departed", "non-finite"))]
    stopped = [r.name for r in bad if r.name not in departed]
    parts = []
    if departed:
        parts.append(f"left the flight envelope ({len(departed)}): {', '.join(departed)}")
    if stopped:
        parts.append(f"stopped with an error ({len(stopped)}): {', '.join(stopped)}")
    where = " Bottom row: their |dV| and |q| up to their last sample, log axis." if panel else ""
    return f" Not in the main panels (they would set the limits): {'; '.join(parts)}.{where}"


def _window_note(window: tuple[float, float] | None) -> str:
    return f"Grey: the morph, t = {window[0]:g}-{window[1]:g} s." if window else ""


def _states(
    runs: list[_Run], window, case, sweep: bool, prefix: str, V_ref: float, h_ref: float
) -> DrawnFigure:
    good = [r for r in runs if not r.excluded]
    quantities = (
        ("dV", "aircraft.V_mps", "dV (m/s)", V_ref),
        ("dH", "aircraft.h_m", "dH (m)", h_ref),
        ("alpha", "aircraft.alpha_deg", "alpha (deg)", 0.0),
        ("q", "aircraft.q_degps", "q (deg/s)", 0.0),
    )
    dwarfs, dwarf_note = _dwarfing(good, ("aircraft.V_mps", "aircraft.h_m"))
    zoomed = [r for r in good if r.law not in dwarfs] if dwarfs else []
    one = {law: [r for r in good if r.law == law] for law in (AISMC.key, ISMC.key)}
    diff = not sweep and all(len(v) == 1 for v in one.values())
    diff_name = f"{AISMC.display_name} - {ISMC.display_name}"
    diff_key = diff_name.replace(" - ", "-")  # the axes' key: "dV AISMC-ISMC"
    diverged = [r for r in runs if r.excluded and r.series is not None]
    t_all = [t for r in good for t in (r.t[0], r.t[-1])] or [0.0, 1.0]
    span = (min(t_all), max(t_all))
    if window:  # the zoom and difference rows: from the morph to one duration after it
        length = window[1] - window[0]
        span = (max(span[0], window[0] - 0.1 * length), min(span[1], window[1] + length))
    rows = [1.0, 1.0] + [1.0] * bool(zoomed) + [0.8] * diff + [0.7] * bool(diverged)

    t_suffix, opening = _paper(kind="states", case=case)
    title = f"{prefix}closed-loop response{t_suffix}"
    laws = ", ".join(_style(law).name for law in _laws(good))
    lines = "one thin line per run, thick: nominal plant" if sweep else "one line per law"
    caption = (
        f"{opening}{laws}: dV = V - {V_ref:g} m/s, dH = h - {h_ref:g} m, alpha and q; "
        f"{lines}. {_window_note(window)}"
    )
    row, when = 2, f"t = {span[0]:g}-{span[1]:g} s"
    if zoomed:
        names = ", ".join(_style(law).name for law in _laws([r for r in good if r.law in dwarfs]))
        caption += f" Row {row + 1}: dV and dH without {names} ({dwarf_note}), {when}."
        row += 1
    if diff:
        caption += f" Row {row + 1}: {diff_name}, which overlap above, {when}."
    caption += _excluded_note(runs, panel=bool(diverged))

    fig, grid, header = captioned_grid(rows, 2, 12.0, 2.4, caption)
    axes: dict[str, Axes] = {}
    for i, (name, key, label, ref) in enumerate(quantities):
        ax = axes[name] = fig.add_subplot(grid[i // 2, i % 2])
        _shade(ax, window)
        for r in good:
            _plot(ax, r, r.series[key] - ref, sweep)
        _finish(ax, label)
    row = 2
    if zoomed:
        for col, (name, key, label, ref) in enumerate(quantities[:2]):
            ax = axes[f"{name} zoom"] = fig.add_subplot(grid[row, col])
            _shade(ax, window)
            for r in zoomed:
                inside = (r.t >= span[0]) & (r.t <= span[1])  # y-limits from the span only
                _plot(ax, r, r.series[key][inside] - ref, sweep, t=r.t[inside])
            ax.set_xlim(*span)
            _finish(ax, f"{label}, zoom")
        row += 1
    if diff:
        a, i_ = one[AISMC.key][0], one[ISMC.key][0]
        for col, (name, key, label, _) in enumerate(quantities[:2]):
            ax = axes[f"{name} {diff_key}"] = fig.add_subplot(grid[row, col])
            _shade(ax, window)
            ax.plot(a.t, a.series[key] - np.interp(a.t, i_.t, i_.series[key]), color="k", lw=1.0)
            ax.set_xlim(*span)
            _finish(ax, label.replace(" (", f" {diff_name} ("))
        row += 1
    if diverged:
        for col, (name, key, label, ref) in enumerate((quantities[0], quantities[3])):
            ax = axes[f"{name} diverged"] = fig.add_subplot(grid[row, col], sharex=axes["dV"])
            _shade(ax, window)
            peak = 0.0
            for r in diverged:  # colour = law; the caption names the runs
                y = np.abs(r.series[key] - ref)
                ax.semilogy(r.t, np.where(y > 0, y, np.nan), color=_style(r.law).color, lw=0.8)
                peak = max(peak, float(np.nanmax(y, initial=0.0)))
            if peak > 0:
                ax.set_ylim(bottom=peak * 1e-6)  # not the round-off before the morph
            ax.set_title(f"runs not ok: |{label.split(' ')[0]}|, log axis", fontsize=9)
            _finish(ax, f"|{label.split(' ')[0]}| ({label.split('(')[1]}")
    _legend(header, good, sweep)
    fig.suptitle(title, fontsize=11)
    return DrawnFigure("states.png", title, caption, fig, axes)


def _controls(runs: list[_Run], window, case, sweep: bool, prefix: str) -> DrawnFigure:
    good = [r for r in runs if not r.excluded]
    quantities = (
        ("elevator", "controller.elevator_deg", "elevator (deg)"),
        ("throttle", "controller.throttle_pct", "throttle (%)"),
    )
    # The commands move in spikes a fraction of a second wide: a row zoomed in time on the
    # largest excursion shows what each law does there.
    excursion = [(_peak(r, key), r, key) for r in good for _, key, _ in quantities]
    detail = None
    if excursion:
        _, r, key = max(excursion, key=lambda e: e[0])
        t0 = float(r.t[np.argmax(np.abs(r.series[key] - r.series[key][0]))])
        span = 0.15 * (window[1] - window[0]) if window else 0.05 * float(r.t[-1] - r.t[0])
        detail = (max(float(r.t[0]), t0 - span / 2), min(float(r.t[-1]), t0 + span))

    t_suffix, opening = _paper(kind="controls", case=case)
    title = f"{prefix}controller outputs{t_suffix}"
    laws = ", ".join(_style(law).name for law in _laws(good))
    lines = "one thin line per run, thick: nominal plant" if sweep else "one line per law"
    caption = f"{opening}{laws}: elevator and throttle commands; {lines}. {_window_note(window)}"
    if detail:
        caption += f" Row 2: t = {detail[0]:.2f}-{detail[1]:.2f} s, the largest excursion."
    caption += _excluded_note(runs, panel=False)

    fig, grid, header = captioned_grid([1.0] + [1.0] * bool(detail), 2, 12.0, 2.6, caption)
    axes: dict[str, Axes] = {}
    for col, (name, key, label) in enumerate(quantities):
        ax = axes[name] = fig.add_subplot(grid[0, col])
        _shade(ax, window)
        for r in good:
            _plot(ax, r, r.series[key], sweep)
        _finish(ax, label)
        if detail:
            ax = axes[f"{name} detail"] = fig.add_subplot(grid[1, col])
            _shade(ax, window)
            for r in good:
                inside = (r.t >= detail[0]) & (r.t <= detail[1])
                _plot(ax, r, r.series[key][inside], sweep, t=r.t[inside])
            ax.set_xlim(*detail)
            _finish(ax, f"{label}, detail")
    _legend(header, good, sweep)
    fig.suptitle(title, fontsize=11)
    return DrawnFigure("controls.png", title, caption, fig, axes)


def _envelopes(
    runs: list[_Run], window, case, prefix: str, V_ref: float, h_ref: float
) -> DrawnFigure:
    good = [r for r in runs if not r.excluded]
    quantities = (
        ("dV", "aircraft.V_mps", "dV (m/s)", V_ref),
        ("dH", "aircraft.h_m", "dH (m)", h_ref),
    )
    t_suffix, opening = _paper(kind="envelopes", case=case)
    title = f"{prefix}dV and dH envelopes per law{t_suffix}"
    counts = ", ".join(
        f"{_style(law).name} {sum(r.law == law for r in good)}" for law in _laws(good)
    )
    caption = (
        f"{opening}Top: per law, the band from the least to the greatest dV and dH over "
        f"its completed runs ({counts}) at each time; bottom: the worst |dV| and |dH| "
        f"over them, log axis. {_window_note(window)}"
        f"{_excluded_note(runs, panel=False)}"
    )
    fig, grid, header = captioned_grid([1.0, 1.0], 2, 12.0, 2.6, caption)
    axes: dict[str, Axes] = {}
    for col, (name, key, label, ref) in enumerate(quantities):
        band = axes[name] = fig.add_subplot(grid[0, col])
        worst = axes[f"|{name}|"] = fig.add_subplot(grid[1, col], sharex=band)
        floor = []
        for law in _laws(good):
            mine = [r for r in good if r.law == law]
            st = _style(law)
            n = min(len(r.t) for r in mine)
            t = mine[0].t[:n]
            stack = np.array([r.series[key][:n] - ref for r in mine])
            lo, hi = stack.min(axis=0), stack.max(axis=0)
            band.fill_between(t, lo, hi, color=st.color, alpha=0.25, lw=0, zorder=st.zorder)
            for edge in (lo, hi):  # the law's line style on the edges tells overlapping bands
                band.plot(t, edge, color=st.color, ls=st.linestyle, lw=1.0, zorder=st.zorder)
            top = np.abs(stack).max(axis=0)
            worst.semilogy(
                t,
                np.where(top > 0, top, np.nan),
                color=st.color,
                ls=st.linestyle,
                lw=st.linewidth * 0.8,
                zorder=st.zorder,
            )
            floor.append(top.max())
        # Before the morph the deviations are round-off (1e-13): start four decades down.
        worst.set_ylim(bottom=max(floor) * 1e-4)
        for ax in (band, worst):
            _shade(ax, window)
        _finish(band, label)
        _finish(worst, f"worst |{label.split(' ')[0]}| ({label.split('(')[1]}")
    _legend(header, good, sweep=True, styled=True)
    fig.suptitle(title, fontsize=11)
    return DrawnFigure("envelopes.png", title, caption, fig, axes)


def build_figures(
    records: list[dict],
    *,
    scenario: str | None = None,
    window: tuple[float, float] | None = None,
    V_ref: float = 170.15,
    h_ref: float = 9144.0,
) -> list[DrawnFigure]:
    """The figures the runs support, open (close them with ``matplotlib.pyplot.close``).

    Parameters
    ----------
    records
        The runner's run records (``name``, ``controller``, ``variation``, ``status``,
        ``error``, ``metrics``, ``csv``).
    scenario
        The scenario's name: ``case1*`` and ``case2*`` name the paper's figures in titles and
        captions, others none; None infers the case (several runs of a law: case 2).
    window
        The morph's ``(start, end)`` in s; None reads it from the schedule columns of the CSVs.
    V_ref, h_ref
        The reference airspeed (m/s) and altitude (m) of dV and dH.

    Returns
    -------
    list of DrawnFigure
        States and controls when any run has results, and the envelopes when some law has
        two or more completed runs.
    """
    runs = _load(records, V_ref)
    good = [r for r in runs if not r.excluded]
    # A sweep (several runs of a law) is drawn in thin lines, even where only one completed.
    sweep = any(sum(r.law == law for r in runs) > 1 for law in _laws(runs))
    case = _paper_case(scenario, sweep)
    window = window or morph_window(runs)
    prefix = f"{scenario}: " if scenario else ""
    out = []
    if good or any(r.series is not None for r in runs):
        out.append(_states(runs, window, case, sweep, prefix, V_ref, h_ref))
    if good:
        out.append(_controls(runs, window, case, sweep, prefix))
    if any(sum(r.law == law for r in good) > 1 for law in _laws(good)):
        out.append(_envelopes(runs, window, case, prefix, V_ref, h_ref))
    return out


def scenario_figures(
    records: list[dict],
    out_dir: str | Path,
    *,
    scenario: str | None = None,
    window: tuple[float, float] | None = None,
    V_ref: float = 170.15,
    h_ref: float = 9144.0,
) -> list[FigureFile]:
    """Draw :func:`build_figures` into ``out_dir`` and list them in ``out_dir/figures.json``.

    Returns the figures written, as ``(file, title, caption)`` with ``file`` relative to
    ``out_dir``; a figure of :data:`FIGURE_FILES` not drawn this time is removed, so the
    directory holds exactly the list.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for d in build_figures(records, scenario=scenario, window=window, V_ref=V_ref, h_ref=h_ref):
        import matplotlib.pyplot as plt  # loaded on Agg by build_figures

        save_png(plt, d.figure, out / d.file)
        written.append(FigureFile(d.file, d.title, d.caption))
    for name in set(FIGURE_FILES) - {f.file for f in written}:
        (out / name).unlink(missing_ok=True)
    manifest = out / "figures.json"
    listing = {"figures": [f._asdict() for f in written]}
    atomic_write(manifest, json.dumps(listing, indent=2, ensure_ascii=False))
    return written


def read_figures(fig_dir: str | Path) -> list[FigureFile]:
    """The figures :func:`scenario_figures` wrote into ``fig_dir`` (empty if none)."""
    manifest = Path(fig_dir) / "figures.json"
    if not manifest.is_file():
        return []
    return [FigureFile(**f) for f in json.loads(manifest.read_text())["figures"]]
