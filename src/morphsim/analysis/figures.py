"""Shared matplotlib set-up: a headless backend, captioned figures and atomic PNG writes."""

from __future__ import annotations

import textwrap
from pathlib import Path

__all__ = ["captioned_grid", "save_png", "subplots"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def subplots(nrows: int, ncols: int, width: float, height: float):
    """``(plt, fig, axes)`` on the Agg backend; ``axes`` is always 2-D."""
    plt = _pyplot()
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(width * ncols, height * nrows),
        constrained_layout=True,
        squeeze=False,
    )
    return plt, fig, axes


def captioned_grid(
    height_ratios: list[float],
    ncols: int,
    width: float,
    row_height: float,
    caption: str,
    fontsize: float = 8.0,
    header_h: float = 0.3,
):
    """``(fig, grid, header)`` on the Agg backend: a figure ``width`` inches wide with a grid of
    rows (``row_height`` inches per unit of ``height_ratios``) between a header strip
    ``header_h`` high (an axes-free Axes, for a legend clear of the data) and a bottom strip
    holding ``caption``, wrapped. Add the axes with ``fig.add_subplot(grid[row, col])``.

    The strips are rows of the layout, so constrained layout keeps them clear of the tick
    labels (a bare ``fig.text`` or an outside legend would overlap them or the title).
    """
    plt = _pyplot()
    chars = max(40, int(width * 72 / (0.52 * fontsize)))  # about the width of a DejaVu Sans line
    lines = textwrap.wrap(caption, chars)
    caption_h = 0.12 + len(lines) * fontsize * 1.35 / 72
    body_h = row_height * sum(height_ratios)
    fig = plt.figure(figsize=(width, header_h + body_h + caption_h), constrained_layout=True)
    outer = fig.add_gridspec(3, 1, height_ratios=[header_h, body_h, caption_h])
    header = fig.add_subplot(outer[0])
    strip = fig.add_subplot(outer[2])
    for ax in (header, strip):
        ax.axis("off")
    strip.text(
        0.0,
        1.0,
        "\n".join(lines),
        fontsize=fontsize,
        va="top",
        ha="left",
        transform=strip.transAxes,
    )
    grid = outer[1].subgridspec(len(height_ratios), ncols, height_ratios=height_ratios)
    return fig, grid, header


def save_png(plt, fig, path: str | Path, dpi: int = 130) -> Path:
    """Write the figure through a temporary file, so a failed run never leaves half a PNG."""
    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(path)
    return path
