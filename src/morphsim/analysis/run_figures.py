"""Figures of a scenario's runs from the runner's CSVs (paper Figs. 6-9 analogues).

* :func:`states_figure`: V, h, alpha, q against time, one line per run (Fig. 6);
* :func:`controls_figure`: elevator and throttle (Fig. 7);
* :func:`envelope_figure`: per controller, the band (min to max over the runs) of dV and dH at
  each time, for perturbation sweeps (Figs. 8-9).

Failed runs are drawn up to their last good time, dashed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from morphsim.analysis.figures import save_png, subplots


def _series(csv: Path) -> dict[str, np.ndarray]:
    with open(csv) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}


def _runs(records: list[dict]):
    for r in records:
        csv = r.get("csv")
        if csv and Path(csv).is_file():
            yield r, _series(Path(csv))


def states_figure(records: list[dict], path: str | Path, V_ref: float = 170.15,
                  h_ref: float = 9144.0) -> Path:  # fmt: skip
    plt, fig, axes = subplots(2, 2, 6.0, 3.5)
    panels = (
        ("aircraft.V_mps", "dV (m/s)", V_ref),
        ("aircraft.h_m", "dH (m)", h_ref),
        ("aircraft.alpha_deg", "alpha (deg)", 0.0),
        ("aircraft.q_degps", "q (deg/s)", 0.0),
    )
    for r, s in _runs(records):
        style = "-" if r["status"] == "ok" else "--"
        for ax, (key, label, ref) in zip(axes.flat, panels, strict=True):
            ax.plot(s["time"], s[key] - ref, style, lw=1.0, label=r["name"])
            ax.set_ylabel(label)
    for ax in axes.flat:
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    return save_png(plt, fig, path)


def controls_figure(records: list[dict], path: str | Path) -> Path:
    plt, fig, axes = subplots(2, 1, 11.0, 3.0)
    axes = axes[:, 0]
    for r, s in _runs(records):
        style = "-" if r["status"] == "ok" else "--"
        axes[0].plot(s["time"], s["controller.elevator_deg"], style, lw=1.0, label=r["name"])
        axes[1].plot(s["time"], s["controller.throttle_pct"], style, lw=1.0, label=r["name"])
    axes[0].set_ylabel("elevator (deg)")
    axes[1].set_ylabel("throttle (%)")
    for ax in axes:
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return save_png(plt, fig, path)


def envelope_figure(records: list[dict], path: str | Path, V_ref: float = 170.15,
                    h_ref: float = 9144.0) -> Path:  # fmt: skip
    controllers = sorted({r["controller"] for r in records})
    plt, fig, axes = subplots(2, 1, 11.0, 3.0)
    axes = axes[:, 0]
    for law in controllers:
        runs = [s for r, s in _runs(records) if r["controller"] == law and r["status"] == "ok"]
        if not runs:
            continue
        n = min(len(s["time"]) for s in runs)
        t = runs[0]["time"][:n]
        for ax, key, ref in ((axes[0], "aircraft.V_mps", V_ref), (axes[1], "aircraft.h_m", h_ref)):
            stack = np.array([s[key][:n] - ref for s in runs])
            ax.fill_between(t, stack.min(axis=0), stack.max(axis=0), alpha=0.35,
                            label=f"{law} ({len(runs)} runs)")  # fmt: skip
    axes[0].set_ylabel("dV (m/s)")
    axes[1].set_ylabel("dH (m)")
    for ax in axes:
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save_png(plt, fig, path)


def scenario_figures(records: list[dict], out_dir: str | Path) -> list[Path]:
    """All three figures of a scenario's records into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        states_figure(records, out / "states.png"),
        controls_figure(records, out / "controls.png"),
        envelope_figure(records, out / "envelopes.png"),
    ]
