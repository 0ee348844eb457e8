"""Small deterministic SVG plots for the certificate and the lot summary.

Hand-written SVG (no matplotlib): byte-stable output, fast to render in
WeasyPrint, and series are decimated to what a printed page can show.
"""
from __future__ import annotations

import math
from html import escape

import numpy as np

MAX_POINTS = 400
COLORS = ["#1f4e79", "#c0392b", "#2e7d32", "#8e44ad", "#b9770e", "#555555"]


def decimate(x, y, n=MAX_POINTS):
    """Min/max decimation keeping the envelope of long series."""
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
    """Round tick values covering [lo, hi]."""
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


def svg_plot(series, xlabel, ylabel, title="", width=480, height=260, logx=False, logy=False,
             errorbars=None, legend="tl"):
    """One SVG chart.

    Parameters
    ----------
    series : list of dict
        Each with ``x``, ``y``, optional ``label``, ``dash`` (bool: dashed
        line), ``style`` ("line",
        "points" or "both"), ``color``.
    errorbars : list of (x, lo, hi), optional
        Vertical bars (e.g. Allan confidence intervals).
    legend : {"tl", "tr", "ml", "mr", "bl", "br"}
        Corner (top/middle/bottom, left/right) of the legend; default top-left.

    Returns
    -------
    str
        ``<svg>`` element text (inline in HTML).
    """
    L, R, T, B = 64, 12, 22 if title else 10, 40
    pw, ph = width - L - R, height - T - B
    tx = (lambda v: np.log10(v)) if logx else (lambda v: np.asarray(v, dtype=float))
    ty = (lambda v: np.log10(v)) if logy else (lambda v: np.asarray(v, dtype=float))
    xs = np.concatenate([tx(np.asarray(s["x"], float)) for s in series if len(s["x"])])
    ys = np.concatenate([ty(np.asarray(s["y"], float)) for s in series if len(s["y"])])
    if errorbars:
        ys = np.concatenate([ys, ty(np.array([e[1] for e in errorbars])),
                             ty(np.array([e[2] for e in errorbars]))])
    fin = np.isfinite(xs)
    x0, x1 = float(xs[fin].min()), float(xs[fin].max())
    fin = np.isfinite(ys)
    y0, y1 = float(ys[fin].min()), float(ys[fin].max())
    if logx:
        x0, x1 = math.floor(x0), math.ceil(x1)
        xt = list(range(int(x0), int(x1) + 1))
    else:
        xt = nice_ticks(x0, x1)
        x0, x1 = min(xt[0], x0), max(xt[-1], x1)
    if logy:
        y0, y1 = math.floor(y0), math.ceil(y1)
        yt = list(range(int(y0), int(y1) + 1))
    else:
        pad = (y1 - y0) * 0.05 or abs(y0) * 1e-3 or 1e-9
        yt = nice_ticks(y0 - pad, y1 + pad)
        y0, y1 = yt[0], yt[-1]
    if x1 == x0:
        x1 = x0 + 1
    if y1 == y0:
        y1 = y0 + 1

    def px(v):
        return L + (v - x0) / (x1 - x0) * pw

    def py(v):
        return T + ph - (v - y0) / (y1 - y0) * ph

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" class="plot">']
    if title:
        out.append(f'<text x="{L}" y="14" class="pt">{escape(title)}</text>')
    out.append(f'<rect x="{L}" y="{T}" width="{pw}" height="{ph}" fill="none" '
               'stroke="#444" stroke-width="0.6"/>')
    for v in xt:
        if x0 <= v <= x1:
            X = px(v)
            lab = f"1e{v}" if logx else _fmt(v)
            out.append(f'<line x1="{X:.1f}" y1="{T}" x2="{X:.1f}" y2="{T + ph}" class="grid"/>')
            out.append(f'<text x="{X:.1f}" y="{T + ph + 13}" text-anchor="middle" '
                       f'class="tk">{lab}</text>')
    for v in yt:
        if y0 <= v <= y1:
            Y = py(v)
            lab = f"1e{v}" if logy else _fmt(v)
            out.append(f'<line x1="{L}" y1="{Y:.1f}" x2="{L + pw}" y2="{Y:.1f}" class="grid"/>')
            out.append(f'<text x="{L - 4}" y="{Y + 3:.1f}" text-anchor="end" '
                       f'class="tk">{lab}</text>')
    out.append(f'<text x="{L + pw / 2:.1f}" y="{height - 6}" text-anchor="middle" '
               f'class="al">{escape(xlabel)}</text>')
    out.append(f'<text transform="translate(12,{T + ph / 2:.1f}) rotate(-90)" '
               f'text-anchor="middle" class="al">{escape(ylabel)}</text>')
    for i, s in enumerate(series):
        c = s.get("color", COLORS[i % len(COLORS)])
        x, y = decimate(s["x"], s["y"])
        X, Y = px(tx(x)), py(ty(y))
        ok = np.isfinite(X) & np.isfinite(Y)
        X, Y = X[ok], Y[ok]
        style = s.get("style", "line")
        if style in ("line", "both") and X.size > 1:
            pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(X, Y))
            dash = ' stroke-dasharray="4,3"' if s.get("dash") else ""
            out.append(f'<polyline points="{pts}" fill="none" stroke="{c}" '
                       f'stroke-width="1"{dash}/>')
        if style in ("points", "both"):
            out.extend(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="2.2" fill="{c}"/>'
                       for a, b in zip(X, Y))
    if errorbars:
        for x, lo, hi in errorbars:
            X = float(px(tx(x)))
            out.append(f'<line x1="{X:.1f}" y1="{float(py(ty(lo))):.1f}" x2="{X:.1f}" '
                       f'y2="{float(py(ty(hi))):.1f}" stroke="#333" stroke-width="0.8"/>')
    labels = [(s.get("label"), s.get("color", COLORS[i % len(COLORS)]))
              for i, s in enumerate(series) if s.get("label")]
    top = {"t": T + 10, "m": T + (ph - 11 * (len(labels) - 1)) // 2,
           "b": T + ph - 5 - 11 * (len(labels) - 1)}.get(legend[:1], T + 10)
    for j, (lab, c) in enumerate(labels):
        yy = top + 11 * j
        if legend[1:] == "r":
            out.append(f'<rect x="{L + pw - 14}" y="{yy - 6}" width="8" height="3" '
                       f'fill="{c}"/>')
            out.append(f'<text x="{L + pw - 18}" y="{yy}" text-anchor="end" '
                       f'class="lg">{escape(lab)}</text>')
            continue
        out.append(f'<rect x="{L + 6}" y="{yy - 6}" width="8" height="3" fill="{c}"/>')
        out.append(f'<text x="{L + 18}" y="{yy}" class="lg">{escape(lab)}</text>')
    out.append("</svg>")
    return "\n".join(out)
