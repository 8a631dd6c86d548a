"""Plots of the TP model's weighting functions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from morphsim.analysis.figures import save_png, subplots

__all__ = ["plot_weights"]


def plot_weights(grids, weights, path: str | Path, names=("lambda", "xi"), hull: str = "") -> Path:
    """One panel per parameter: each weighting function on its grid (markers) and between."""
    plt, fig, axes = subplots(1, len(grids), 4.8, 3.6)
    for ax, grid, W, name in zip(axes[0], grids, weights, names, strict=True):
        fine = np.linspace(grid[0], grid[-1], 400)
        for k in range(W.shape[1]):
            (line,) = ax.plot(fine, np.interp(fine, grid, W[:, k]), label=f"w{k + 1}({name})")
            ax.plot(grid, W[:, k], ".", color=line.get_color(), ms=3)
        ax.plot(grid, W.sum(axis=1), "k:", lw=0.8, label="sum")
        ax.set_xlabel(name)
        ax.set_ylim(-0.05, 1.1)
        ax.legend(fontsize=7)
        ax.set_title(f"weighting functions of {name}" + (f" ({hull})" if hull else ""))
    return save_png(plt, fig, path)
