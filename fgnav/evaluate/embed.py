"""Pieces of a self-contained HTML report: matplotlib figures as embedded PNG, number cells, colours, CSS.

Figures are drawn on matplotlib's Agg canvas (no pyplot, no global backend change) and embedded as base64
``data:`` URIs; curves are decimated to at most ``MAX_POINTS`` points (:func:`step`).
"""

from __future__ import annotations

import base64
import html
import io
import math

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

MAX_POINTS = 1500
DPI = 100
_COLORS = {"ekf": "#1f77b4", "ekf-rts": "#17becf", "batch": "#d62728", "isam2": "#2ca02c",
           "isam2-online": "#9467bd", "fixedlag": "#ff7f0e", "spp": "#7f7f7f"}
_EXTRA_COLORS = ("#8c564b", "#e377c2", "#bcbd22", "#393b79")

CSS = """
body { font-family: sans-serif; margin: 18px; color: #222; max-width: 1380px; }
h1 { font-size: 22px; } h2 { font-size: 18px; border-bottom: 1px solid #ccc; margin-top: 28px; }
table { border-collapse: collapse; font-size: 12px; margin: 8px 0; }
th, td { border: 1px solid #bbb; padding: 3px 6px; text-align: right; }
th { background: #f0f0f0; text-align: left; }
td.pass { background: #d9f2d9; } td.fail { background: #f8d0d0; } td.na { color: #999; }
span.ok { color: #1a7f1a; } span.off { color: #b03030; }
img { max-width: 100%; display: block; margin: 6px 0; }
p.note { font-size: 12px; color: #555; max-width: 1100px; }
"""


def color(method: str, k: int) -> str:
    """The method's colour (a fixed one for the known methods, else the k-th spare colour)."""
    return _COLORS.get(method, _EXTRA_COLORS[k % len(_EXTRA_COLORS)])


def step(n: int) -> int:
    """Decimation step that leaves at most ``MAX_POINTS`` of ``n`` points."""
    return max(1, int(math.ceil(n / MAX_POINTS)))


def set_margins(fig: Figure, left: float = 0.9, right: float = 0.2, bottom: float = 0.55, top: float = 0.4,
                hgap: float = 0.15, wgap: float = 0.0) -> None:
    """Fixed margins around a figure's grid of axes and gaps between them, in inches.

    For figures whose labels are known in advance this replaces ``tight_layout``, which measures every tick
    label's text (1.5 s of the paper report's 5 s). ``left`` holds the y tick labels and label, ``bottom`` the
    x tick labels and label, ``top`` the title; ``hgap``/``wgap`` separate rows and columns (matplotlib takes
    them as fractions of the mean axes height and width)."""
    w, h = fig.get_size_inches()
    rows, cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    axes_h = (h - top - bottom - (rows - 1) * hgap) / rows
    axes_w = (w - left - right - (cols - 1) * wgap) / cols
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h, top=1.0 - top / h,
                        hspace=hgap / axes_h, wspace=wgap / axes_w)


def png(fig: Figure) -> str:
    """The figure as a PNG ``data:`` URI."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def img(fig: Figure, alt: str) -> str:
    """An ``<img>`` element holding the figure."""
    return f'<img src="{png(fig)}" alt="{html.escape(alt)}">'


def fmt(x, digits: int = 3) -> str:
    """A number for a table cell (``&ndash;`` for None and non-finite values)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "&ndash;"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    ax = abs(x)
    if ax != 0 and (ax < 1e-2 or ax >= 1e7):
        return f"{x:.{digits - 1}e}"
    if ax >= 10 ** digits:
        return f"{x:.0f}"
    return f"{x:.{digits}g}"
