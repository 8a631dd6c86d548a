"""Shared matplotlib set-up: a headless backend and atomic PNG writes."""

from __future__ import annotations

from pathlib import Path


def subplots(nrows: int, ncols: int, width: float, height: float):
    """``(plt, fig, axes)`` on the Agg backend; ``axes`` is always 2-D."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows),
                             constrained_layout=True, squeeze=False)  # fmt: skip
    return plt, fig, axes


def save_png(plt, fig, path: str | Path, dpi: int = 130) -> Path:
    """Write the figure through a temporary file, so a failed run never leaves half a PNG."""
    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(path)
    return path
