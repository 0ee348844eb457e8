"""Small deterministic SVG plots for the certificate and the lot summary.

Hand-written SVG (no matplotlib): byte-stable output, fast to render in
WeasyPrint, and series are decimated to what a printed page can show.  Styles
are presentation attributes, so a plot looks the same inline in HTML and as an
``<img>`` (the certificate), where no page CSS reaches it.
"""
from __future__ import annotations

import math
from html import escape
from types import SimpleNamespace

import numpy as np

from . import plot_lettering

MAX_POINTS = 400
#: Font of the plot text: the certificate's bundled face (an @font-face of its stylesheet),
#: then what a browser showing the lot summary has.
FONT = "CertSans, DejaVu Sans, sans-serif"
COLORS = ["#1f4e79", "#c0392b", "#2e7d32", "#8e44ad", "#b9770e", "#555555"]


def decimate(x, y, n=MAX_POINTS):
    """Min/max decimation keeping the envelope of long series.

    Parameters
    ----------
    x, y : array_like
        A series (any units).
    n : int
        Most points kept.

    Returns
    -------
    (ndarray, ndarray)
        The decimated series (the input when it is short).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.size <= n:
        return x, y
    k = int(math.ceil(x.size / (n / 2)))
    m = (x.size // k) * k
    xs = x[:m].reshape(-1, k)
    ys = y[:m].reshape(-1, k)
    imin, imax = ys.argmin(axis=1), ys.argmax(axis=1)
    r = np.arange(xs.shape[0])
    first = np.minimum(imin, imax)
    second = np.maximum(imin, imax)
    xo = np.column_stack([xs[r, first], xs[r, second]]).ravel()
    yo = np.column_stack([ys[r, first], ys[r, second]]).ravel()
    return xo, yo


def nice_ticks(lo, hi, n=5):
    """Round tick values covering [lo, hi].

    Parameters
    ----------
    lo, hi : float
        The range, any unit.
    n : int
        About this many ticks.

    Returns
    -------
    list of float
        Tick values.
    """
    if not np.isfinite(lo) or not np.isfinite(hi):
        return [0.0, 1.0]
    if hi <= lo:
        hi = lo + (abs(lo) if lo else 1.0) * 1e-3 + 1e-12
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw), default=10 * mag)
    start = math.floor(lo / step) * step
    ticks = []
    v = start
    while v <= hi + step * 0.5:
        ticks.append(round(v, 12))
        v += step
    return ticks


def _fmt(v):
    if v == 0:
        return "0"
    a = abs(v)
    if 1e-3 <= a < 1e4:
        return f"{v:.6g}"
    return f"{v:.1e}".replace("e-0", "e-").replace("e+0", "e")


def _axis(lo, hi, log, n, floor=None):
    """(lo, hi, ticks) of one axis in plot coordinates (log10 when ``log``).

    ``floor``: the axis starts exactly there (no padding below), e.g. 0 for counts.
    """
    if log:
        lo, hi = math.floor(lo), math.ceil(hi)
        return lo, hi, list(range(int(lo), int(hi) + 1))
    pad = (hi - lo) * 0.05 or abs(lo) * 1e-3 or 1e-9
    t = nice_ticks(lo - pad if floor is None else floor, hi + pad, n)
    if floor is not None:
        t = [v for v in t if v >= floor]
    # the frame ends at the last tick or just above the data, whichever is higher
    return (t[0] if floor is None else floor), max(t[-1], hi + pad), t


def svg_plot(series, xlabel, ylabel, title="", width=400, height=215, logx=False, logy=False,
             errorbars=None, y2label=None, ymin=None, lettering="svg"):
    """One SVG chart.

    Cheap to render by construction (WeasyPrint draws every SVG node in
    Python, about 1 ms per text and 0.5 ms per circle): the grid is one path,
    the markers of a series are one path of small squares, the error bars are
    one path, and there are about five ticks per axis.

    Parameters
    ----------
    series : list of dict
        Each with ``x``, ``y``, optional ``label``, ``dash`` (bool: dashed
        line), ``style`` ("line", "points", "both" or "none": only widens the
        axes), ``color``, ``axis`` (1, default, or 2: the right-hand axis).
    errorbars : list of (x, lo, hi), optional
        Vertical bars (e.g. Allan confidence intervals), on the left axis.
    y2label : str, optional
        Label of the right-hand axis (linear), used by series with ``axis=2``.
    ymin : float, optional
        Start of the left axis (linear), e.g. 0 for counts; default: the data
        minimum less 5 %, rounded to a tick.
    lettering : {"svg", "html"}
        "svg": every label is an SVG ``<text>`` (the lot summary, shown by
        browsers).  "html": the SVG has no text; its labels are returned with
        it (:class:`Figure`), to be set as a few HTML blocks over the image
        (the certificate: WeasyPrint lays SVG text out letter by letter, HTML
        text a line at a time; :func:`lettering_html`, docs/certificates.md).

    Returns
    -------
    str or Figure
        ``<svg>`` element text (inline in HTML), or with ``lettering="html"``
        a :class:`Figure` (the SVG without text and its labels).  The legend
        (series with a ``label``) is drawn below the axes, two entries per
        row, so it never hides data: the SVG is ``height`` plus 13 px per row
        of the legend.
    """
    if lettering not in ("svg", "html"):
        raise ValueError(f"lettering must be 'svg' or 'html', not {lettering!r}")
    f = _frame(series, width, height, title, logx, logy, errorbars, y2label, ymin)
    labels = [(s.get("label"), s.get("color", COLORS[i % len(COLORS)]))
              for i, s in enumerate(series) if s.get("label")]
    cols = 2 if all(len(lab) <= 28 for lab, _ in labels) else 1
    full_h = height + 13 * ((len(labels) + cols - 1) // cols) + (4 if labels else 0)
    cv = _Canvas(lettering, [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" '
                             f'height="{full_h}" viewBox="0 0 {width} {full_h}" '
                             f'font-family="{FONT}" class="plot">'])
    if title:
        cv.text("title", f'<text x="{f.L}" y="14" font-size="11" font-weight="bold">'
                f'{escape(title)}</text>', f.L, 14, title, 11, bold=True)
    _axes(cv, f, xlabel, ylabel, y2label, width, height)
    _marks(cv, f, series, errorbars)
    # legend below the axes (two entries per row when they fit): it never hides data
    for j, (lab, c) in enumerate(labels):
        xx = f.L + (f.pw // 2) * (j % cols)
        yy = height + 13 * (j // cols) + 10
        cv.out.append(f'<rect x="{xx}" y="{yy - 6}" width="10" height="3" fill="{c}"/>')
        cv.text("legend", f'<text x="{xx + 14}" y="{yy}" font-size="10">{escape(lab)}</text>',
                xx + 14, yy, lab, 10)
    cv.out.append("</svg>")
    svg = "\n".join(cv.out)
    if lettering == "svg":
        return svg
    return plot_lettering.Figure(svg, width, full_h, tuple(cv.texts))


class _Canvas:
    """The SVG elements of a chart and its labels (:class:`Label`), as they are drawn."""

    def __init__(self, lettering, out):
        self.lettering, self.out, self.texts = lettering, out, []

    def text(self, role, svg, x, y, s, size, anchor="start", fill=None, bold=False, rotate=0):
        """One label: its :class:`Label`, and its SVG ``<text>`` (lettering "svg")."""
        self.texts.append(plot_lettering.Label(x, y, s, size, anchor, fill, bold, rotate, role))
        if self.lettering == "svg":
            self.out.append(svg)


def _frame(series, width, height, title, logx, logy, errorbars, y2label, ymin):
    """Margins (px), axis ranges and ticks of a chart, and its data-to-pixel maps."""
    L, R, T, B = 58, (48 if y2label else 12), 24 if title else 10, 40
    pw, ph = width - L - R, height - T - B
    tx = (lambda v: np.log10(v)) if logx else (lambda v: np.asarray(v, dtype=float))
    ty = (lambda v: np.log10(v)) if logy else (lambda v: np.asarray(v, dtype=float))
    s1 = [s for s in series if s.get("axis", 1) == 1]
    s2 = [s for s in series if s.get("axis", 1) == 2]
    xs = np.concatenate([tx(np.asarray(s["x"], float)) for s in series if len(s["x"])])
    ys = np.concatenate([ty(np.asarray(s["y"], float)) for s in s1 if len(s["y"])])
    if errorbars:
        ys = np.concatenate([ys, ty(np.array([e[1] for e in errorbars])),
                             ty(np.array([e[2] for e in errorbars]))])
    fin = np.isfinite(xs)
    x0, x1 = float(xs[fin].min()), float(xs[fin].max())
    if logx:
        x0, x1 = math.floor(x0), math.ceil(x1)
        xt = list(range(int(x0), int(x1) + 1))
    else:
        xt = nice_ticks(x0, x1, 4)
        x0, x1 = min(xt[0], x0), max(xt[-1], x1)
    fin = np.isfinite(ys)
    y0, y1, yt = _axis(float(ys[fin].min()), float(ys[fin].max()), logy, 4,
                       None if logy else ymin)
    if x1 == x0:
        x1 = x0 + 1
    if y1 == y0:
        y1 = y0 + 1
    z0 = z1 = zt = None
    if s2:
        zs = np.concatenate([np.asarray(s["y"], float) for s in s2 if len(s["y"])])
        zs = zs[np.isfinite(zs)]
        z0, z1, zt = _axis(float(zs.min()), float(zs.max()), False, 3)
        if z1 == z0:
            z1 = z0 + 1
    return SimpleNamespace(
        L=L, T=T, pw=pw, ph=ph, tx=tx, ty=ty, logx=logx, logy=logy, s2=s2,
        x0=x0, x1=x1, xt=xt, y0=y0, y1=y1, yt=yt, z0=z0, z1=z1, zt=zt,
        px=lambda v: L + (v - x0) / (x1 - x0) * pw,
        py=lambda v: T + ph - (v - y0) / (y1 - y0) * ph,
        pz=lambda v: T + ph - (v - z0) / (z1 - z0) * ph)


def _axes(cv, f, xlabel, ylabel, y2label, width, height):
    """The grid, the frame, the tick labels and the axis labels of a chart."""
    L, T, pw, ph = f.L, f.T, f.pw, f.ph
    grid, ticks = [], []
    for v in f.xt:
        if f.x0 <= v <= f.x1:
            X = f.px(v)
            grid.append(f"M{X:.1f},{T}V{T + ph}")
            lab = f"1e{v}" if f.logx else _fmt(v)
            ticks.append(("xtick", f'<text x="{X:.1f}" y="{T + ph + 14}" text-anchor="middle" '
                          f'font-size="10" fill="#333">{lab}</text>',
                          X, T + ph + 14, lab, 10, "middle", "#333"))
    for v in f.yt:
        if f.y0 <= v <= f.y1:
            Y = f.py(v)
            grid.append(f"M{L},{Y:.1f}H{L + pw}")
            lab = f"1e{v}" if f.logy else _fmt(v)
            ticks.append(("ytick", f'<text x="{L - 4}" y="{Y + 3:.1f}" text-anchor="end" '
                          f'font-size="10" fill="#333">{lab}</text>',
                          L - 4, Y + 3, lab, 10, "end", "#333"))
    cv.out.append(f'<path d="{"".join(grid)}" fill="none" stroke="#ddd" stroke-width="0.5"/>')
    cv.out.append(f'<rect x="{L}" y="{T}" width="{pw}" height="{ph}" fill="none" '
                  'stroke="#444" stroke-width="0.6"/>')
    for t in ticks:
        cv.text(*t)
    cv.text("xlabel", f'<text x="{L + pw / 2:.1f}" y="{height - 6}" text-anchor="middle" '
            f'font-size="11" fill="#111">{escape(xlabel)}</text>',
            L + pw / 2, height - 6, xlabel, 11, "middle", "#111")
    cv.text("ylabel", f'<text transform="translate(12,{T + ph / 2:.1f}) rotate(-90)" '
            f'text-anchor="middle" font-size="11" fill="#111">{escape(ylabel)}</text>',
            12, T + ph / 2, ylabel, 11, "middle", "#111", rotate=-90)
    if f.s2:
        for v in f.zt:
            if f.z0 <= v <= f.z1:
                cv.text("y2tick", f'<text x="{L + pw + 4}" y="{f.pz(v) + 3:.1f}" '
                        f'font-size="10" fill="#333">{_fmt(v)}</text>', L + pw + 4,
                        f.pz(v) + 3, _fmt(v), 10, fill="#333")
        cv.text("y2label", f'<text transform="translate({width - 8},{T + ph / 2:.1f}) '
                f'rotate(90)" text-anchor="middle" font-size="11" fill="#111">'
                f'{escape(y2label)}</text>',
                width - 8, T + ph / 2, y2label, 11, "middle", "#111", rotate=90)


def _marks(cv, f, series, errorbars):
    """The lines and markers of every series, and the error bars."""
    for i, s in enumerate(series):
        c = s.get("color", COLORS[i % len(COLORS)])
        style = s.get("style", "line")
        if style == "none":
            continue
        x, y = decimate(s["x"], s["y"])
        X = f.px(f.tx(x))
        Y = f.pz(np.asarray(y, float)) if s.get("axis", 1) == 2 else f.py(f.ty(y))
        ok = np.isfinite(X) & np.isfinite(Y)
        X, Y = X[ok], Y[ok]
        if style in ("line", "both") and X.size > 1:
            pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(X, Y))
            dash = ' stroke-dasharray="4,3"' if s.get("dash") else ""
            cv.out.append(f'<polyline points="{pts}" fill="none" stroke="{c}" '
                          f'stroke-width="1"{dash}/>')
        if style in ("points", "both") and X.size:
            d = "".join(f"M{a - 2:.1f},{b - 2:.1f}h4v4h-4z" for a, b in zip(X, Y))
            cv.out.append(f'<path d="{d}" fill="{c}" class="mk"/>')
    if errorbars:
        px, py, tx, ty = f.px, f.py, f.tx, f.ty
        d = "".join(f"M{float(px(tx(x))):.1f},{float(py(ty(lo))):.1f}V{float(py(ty(hi))):.1f}"
                    for x, lo, hi in errorbars)
        cv.out.append(f'<path d="{d}" stroke="#333" stroke-width="0.8" class="eb"/>')
