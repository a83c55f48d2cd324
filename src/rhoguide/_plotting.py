"""Figure plumbing shared by every package that draws: a figure on its own Agg canvas and an
atomic PNG writer (a plain helper of layer 0, like ``_io``). matplotlib's object-oriented API:
no pyplot state, safe in worker processes. The figures themselves live with what they show:
``rhoguide.learning.figures`` (loss curves, density error) and ``rhoguide.evaluation.figures``.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rhoguide._io import atomic_path

PathArg = str | PathLike[str]
#: Resolution of every saved figure.
DPI = 150


def new_figure(
    ncols: int = 1, width: float = 6.4, height: float = 4.8
) -> tuple[Figure, list[Axes]]:
    """A constrained-layout figure with ``ncols`` axes in a row, on its own Agg canvas."""
    fig = Figure(figsize=(width * ncols, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return fig, axes


def save_figure(fig: Figure, path: PathArg) -> Path:
    """Write ``fig`` as PNG at ``DPI`` (creating the folder) and free it."""
    out = Path(path)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=DPI, format="png")
    fig.clear()
    return out
