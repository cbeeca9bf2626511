"""A matplotlib Figure on the Agg canvas (no pyplot, no global backend) and its atomic PNG."""

from __future__ import annotations

from pathlib import Path

from spodify.io import atomic_path


def new_figure(figsize: tuple[float, float], dpi: float | None = None):
    """A Figure drawn by Agg, off-screen; pyplot's state and backend are left alone."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path: str | Path, dpi: float = 120) -> Path:
    """Write `fig` as a PNG, whole or not at all (`spodify.io.atomic_path`); returns the path."""
    path = Path(path)
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


__all__ = ["new_figure", "save_png"]
