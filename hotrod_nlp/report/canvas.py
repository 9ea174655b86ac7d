"""The report's figure plumbing: the :class:`Figure` record, the fixed sizes, the colours, the Agg canvas.

Every figure is a PNG of a fixed pixel size (:data:`FIGURE_SIZES`, figure inches x
:data:`DPI`), drawn on matplotlib's Agg canvas without pyplot (no display, no
global state).  The HTML report embeds the same bytes as ``data:`` URIs
(:meth:`Figure.data_uri`); the markdown report links the PNG files.

matplotlib is imported inside :func:`new_figure` only: it takes seconds to import, and
``import hotrod_nlp.report`` (e.g. for :func:`hotrod_nlp.report.check_output`) must not
pay for it before a figure is drawn.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field

__all__ = ["DPI", "FIGURE_SIZES", "COLOURS", "BASELINE_COLOURS", "Figure", "failed_figure", "new_figure", "png_bytes"]

#: Dots per inch of every figure.
DPI = 100
#: Figure size in inches by kind; the PNG is ``(width * DPI, height * DPI)`` pixels.
FIGURE_SIZES = {
    "data_model": (10.0, 6.5),
    "residuals": (10.0, 8.0),
    "finding": (6.0, 3.2),
    "validation": (10.0, 6.0),
    "closed_loop": (10.0, 6.5),
}

#: Colour of each kind of curve (matplotlib colour names).
COLOURS = {"data": "0.55", "arx": "tab:orange", "fit": "tab:blue", "extended": "tab:green",
           "tuned": "tab:blue", "bound": "tab:red", "sp": "black"}
#: Colours of the baseline tunings in the closed-loop figure, in turn.
BASELINE_COLOURS = ("tab:orange", "tab:purple", "tab:brown", "tab:olive", "tab:cyan")


@dataclass(frozen=True)
class Figure:
    """One figure of the report: ``name`` (file stem), ``section``, ``caption``, ``png`` bytes, pixel size.

    A figure whose drawing raised has no PNG and its one-line reason in ``failed``
    (:func:`failed_figure`): the report shows the reason in the figure's place and writes no file.
    """

    name: str
    section: str
    title: str
    caption: str
    png: bytes = field(repr=False)
    width: int = 0
    height: int = 0
    failed: str = ""

    @property
    def filename(self) -> str:
        """The PNG's file name beside the report: ``<name>.png``."""
        return f"{self.name}.png"

    def data_uri(self) -> str:
        """The PNG as a ``data:image/png;base64,...`` URI (the HTML report embeds it)."""
        return "data:image/png;base64," + base64.b64encode(self.png).decode("ascii")


def failed_figure(name: str, section: str, title: str, reason: str) -> Figure:
    """The placeholder of figure ``name`` whose drawing failed: no PNG, ``reason`` in ``failed``."""
    return Figure(name, section, title, f"{title}: {reason}", b"", failed=reason)


def new_figure(kind, nrows=1, ncols=1, **kw):
    """A matplotlib Figure of :data:`FIGURE_SIZES` ``[kind]`` on an Agg canvas, and its axes.

    No pyplot: no display, no global figure list.  ``kw`` goes to ``Figure.subplots``;
    the axes are always a 2-D array (``squeeze=False``).
    """
    # lazy: matplotlib is heavy (seconds to import) and only needed once a figure is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=FIGURE_SIZES[kind], dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def png_bytes(fig) -> tuple[bytes, int, int]:
    """``(png, width, height)`` of a figure made by :func:`new_figure` (pixels, no metadata).

    One draw of the canvas, then the RGBA buffer written as PNG exactly as ``savefig(format="png")``
    writes it (``matplotlib.image.imsave`` with the figure's DPI): with a layout engine ``savefig``
    draws twice, once to lay the figure out with rendering disabled and once to render, where one
    draw does both.  The same bytes (checked on every figure of the Hot Rod report) for about a fifth
    less CPU per report.  No ``bbox_inches="tight"``: the pixel size stays the figure size x DPI.
    """
    # lazy: matplotlib is heavy; it is loaded by the time a figure is drawn (new_figure)
    from matplotlib.image import imsave

    fig.canvas.draw()
    buf = io.BytesIO()
    imsave(buf, fig.canvas.buffer_rgba(), format="png", origin="upper", dpi=fig.dpi, metadata={"Software": None})
    w, h = fig.canvas.get_width_height()
    return buf.getvalue(), int(w), int(h)
