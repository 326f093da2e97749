"""Figures of the experiments: one matplotlib setup, one way to save.

Every experiment figure is a :class:`matplotlib.figure.Figure` on an Agg canvas (no
pyplot, no display, no global figure registry), made by :func:`figure` and written by
:func:`save`:

    fig = figure(10.0, 3.8, dpi)            # inches, dots per inch
    ax = fig.add_subplot(1, 2, 1)
    ...
    return save(fig, ctx.path("curve.png"))  # tight layout, PNG, palette-compressed

``save`` lays the figure out (``tight_layout``, unless ``tight=False`` for figures that set
their own ``subplots_adjust``), writes a PNG at the figure's dpi, re-saves it with an
adaptive 128-colour palette (:func:`shrink_png`: 3-4x smaller files, the figures are
committed under docs/results/) and clears the figure. :func:`placeholder` is the figure of
a panel with nothing to show (a one-line message), so that a report's figure list does
not depend on the data.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["figure", "save", "shrink_png", "placeholder"]


def figure(width: float, height: float, dpi: int):
    """A blank figure of ``width`` x ``height`` inches at ``dpi`` on an Agg canvas."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save(fig, path, *, tight: bool = True) -> Path:
    """Write ``fig`` as a palette PNG at ``path`` (at the figure's dpi) and clear it.

    Returns
    -------
    Path
        ``path``, for ``Result.figures``.
    """
    if tight:
        fig.tight_layout()
    fig.savefig(path)
    fig.clear()
    return shrink_png(path)


def shrink_png(path, colors: int = 128) -> Path:
    """Re-save a PNG with an adaptive palette of ``colors`` colours (3-4x smaller files)."""
    from PIL import Image

    path = Path(path)
    with Image.open(path) as im:
        q = im.convert("RGB").quantize(colors=colors, dither=Image.Dither.NONE)
    q.save(path, optimize=True)
    return path


def placeholder(path, text: str, dpi: int) -> Path:
    """A small figure holding one line of ``text`` (a panel with nothing to draw)."""
    fig = figure(4.0, 2.0, dpi)
    fig.text(0.1, 0.5, text, fontsize=9)
    return save(fig, path, tight=False)
