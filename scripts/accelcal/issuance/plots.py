"""Small deterministic SVG plots for the certificate and the lot summary.

Hand-written SVG (no matplotlib): byte-stable output, fast to render in
WeasyPrint, and series are decimated to what a printed page can show.  Styles
are presentation attributes, so a plot looks the same inline in HTML and as an
``<img>`` (the certificate), where no page CSS reaches it.
"""
from __future__ import annotations

import math
from html import escape

import numpy as np

MAX_POINTS = 400
#: Font of the plot text: the certificate's bundled face (an @font-face of its stylesheet),
#: then what a browser showing the lot summary has.
FONT = "CertSans, DejaVu Sans, sans-serif"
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

    def px(v):
        return L + (v - x0) / (x1 - x0) * pw

    def py(v):
        return T + ph - (v - y0) / (y1 - y0) * ph

    def pz(v):
        return T + ph - (v - z0) / (z1 - z0) * ph

    labels = [(s.get("label"), s.get("color", COLORS[i % len(COLORS)]))
              for i, s in enumerate(series) if s.get("label")]
    cols = 2 if all(len(lab) <= 28 for lab, _ in labels) else 1
    full_h = height + 13 * ((len(labels) + cols - 1) // cols) + (4 if labels else 0)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{full_h}" '
           f'viewBox="0 0 {width} {full_h}" font-family="{FONT}" class="plot">']
    texts = []

    def text(role, svg, x, y, s, size, anchor="start", fill=None, bold=False, rotate=0):
        """One label: its :class:`Label`, and its SVG ``<text>`` (lettering "svg")."""
        texts.append(Label(x, y, s, size, anchor, fill, bold, rotate, role))
        if lettering == "svg":
            out.append(svg)

    if title:
        text("title", f'<text x="{L}" y="14" font-size="11" font-weight="bold">'
             f'{escape(title)}</text>', L, 14, title, 11, bold=True)
    grid, ticks = [], []
    for v in xt:
        if x0 <= v <= x1:
            X = px(v)
            grid.append(f"M{X:.1f},{T}V{T + ph}")
            lab = f"1e{v}" if logx else _fmt(v)
            ticks.append(("xtick", f'<text x="{X:.1f}" y="{T + ph + 14}" text-anchor="middle" '
                          f'font-size="10" fill="#333">{lab}</text>',
                          X, T + ph + 14, lab, 10, "middle", "#333"))
    for v in yt:
        if y0 <= v <= y1:
            Y = py(v)
            grid.append(f"M{L},{Y:.1f}H{L + pw}")
            lab = f"1e{v}" if logy else _fmt(v)
            ticks.append(("ytick", f'<text x="{L - 4}" y="{Y + 3:.1f}" text-anchor="end" '
                          f'font-size="10" fill="#333">{lab}</text>',
                          L - 4, Y + 3, lab, 10, "end", "#333"))
    out.append(f'<path d="{"".join(grid)}" fill="none" stroke="#ddd" stroke-width="0.5"/>')
    out.append(f'<rect x="{L}" y="{T}" width="{pw}" height="{ph}" fill="none" '
               'stroke="#444" stroke-width="0.6"/>')
    for t in ticks:
        text(*t)
    text("xlabel", f'<text x="{L + pw / 2:.1f}" y="{height - 6}" text-anchor="middle" '
         f'font-size="11" fill="#111">{escape(xlabel)}</text>',
         L + pw / 2, height - 6, xlabel, 11, "middle", "#111")
    text("ylabel", f'<text transform="translate(12,{T + ph / 2:.1f}) rotate(-90)" '
         f'text-anchor="middle" font-size="11" fill="#111">{escape(ylabel)}</text>',
         12, T + ph / 2, ylabel, 11, "middle", "#111", rotate=-90)
    if s2:
        for v in zt:
            if z0 <= v <= z1:
                text("y2tick", f'<text x="{L + pw + 4}" y="{pz(v) + 3:.1f}" font-size="10" '
                     f'fill="#333">{_fmt(v)}</text>', L + pw + 4, pz(v) + 3, _fmt(v), 10,
                     fill="#333")
        text("y2label", f'<text transform="translate({width - 8},{T + ph / 2:.1f}) rotate(90)" '
             f'text-anchor="middle" font-size="11" fill="#111">{escape(y2label)}</text>',
             width - 8, T + ph / 2, y2label, 11, "middle", "#111", rotate=90)
    for i, s in enumerate(series):
        c = s.get("color", COLORS[i % len(COLORS)])
        style = s.get("style", "line")
        if style == "none":
            continue
        x, y = decimate(s["x"], s["y"])
        X = px(tx(x))
        Y = pz(np.asarray(y, float)) if s.get("axis", 1) == 2 else py(ty(y))
        ok = np.isfinite(X) & np.isfinite(Y)
        X, Y = X[ok], Y[ok]
        if style in ("line", "both") and X.size > 1:
            pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(X, Y))
            dash = ' stroke-dasharray="4,3"' if s.get("dash") else ""
            out.append(f'<polyline points="{pts}" fill="none" stroke="{c}" '
                       f'stroke-width="1"{dash}/>')
        if style in ("points", "both") and X.size:
            d = "".join(f"M{a - 2:.1f},{b - 2:.1f}h4v4h-4z" for a, b in zip(X, Y))
            out.append(f'<path d="{d}" fill="{c}" class="mk"/>')
    if errorbars:
        d = "".join(f"M{float(px(tx(x))):.1f},{float(py(ty(lo))):.1f}V{float(py(ty(hi))):.1f}"
                    for x, lo, hi in errorbars)
        out.append(f'<path d="{d}" stroke="#333" stroke-width="0.8" class="eb"/>')
    # legend below the axes (two entries per row when they fit): it never hides data
    for j, (lab, c) in enumerate(labels):
        xx = L + (pw // 2) * (j % cols)
        yy = height + 13 * (j // cols) + 10
        out.append(f'<rect x="{xx}" y="{yy - 6}" width="10" height="3" fill="{c}"/>')
        text("legend", f'<text x="{xx + 14}" y="{yy}" font-size="10">{escape(lab)}</text>',
             xx + 14, yy, lab, 10)
    out.append("</svg>")
    svg = "\n".join(out)
    if lettering == "svg":
        return svg
    return Figure(svg, width, full_h, tuple(texts))


# --- plot lettering as HTML (the certificate) -------------------------------------------
#
# WeasyPrint lays out SVG text one letter at a time (a Pango layout per letter, ≈ 60 µs a
# letter, ≈ 150 µs a <text>), HTML text a line at a time (≈ 0.2 ms a line, ≈ 2 µs a
# glyph), but every HTML box costs ≈ 0.8 ms.  So the labels of a row of plots are set as
# few blocks positioned over the images: labels on one baseline become one line (the gaps
# made of Unicode spaces of known advance: the titles, the x tick labels, the x axis
# labels, a row of the legends), lines of one style at one x with evenly spaced baselines
# become one block (line height = their pitch: the tick labels of a y axis, the rows of
# the legends), every other label a block of its own (the turned y axis labels).  The
# positions are those of the SVG text they replace (docs/certificates.md).

#: roles of labels whose lines of a row of plots are merged (:func:`_rows`); the tick
#: labels of a y axis are a column of lines instead
ROW_ROLES = frozenset({"title", "xtick", "xlabel", "legend"})


class Label:
    """One label of a plot: what an SVG ``<text>`` draws.

    ``x``, ``y``: the anchor point on the baseline; ``anchor``: "start", "middle" or
    "end"; ``size``: font size; ``rotate``: degrees about the anchor point (SVG sense,
    clockwise on the page), 0 for horizontal text; ``role``: "title", "xtick", "ytick",
    "xlabel", "ylabel", "y2tick", "y2label" or "legend".  Lengths in the units of the
    SVG (:class:`Figure`) or in pt (:meth:`Figure.placed`).
    """

    __slots__ = ("x", "y", "text", "size", "anchor", "fill", "bold", "rotate", "role")

    def __init__(self, x, y, text, size, anchor="start", fill=None, bold=False, rotate=0,
                 role=""):
        self.x, self.y, self.text, self.size = float(x), float(y), str(text), float(size)
        self.anchor, self.fill, self.bold, self.rotate = anchor, fill, bool(bold), rotate
        self.role = role

    def moved(self, scale, dx=0.0, dy=0.0):
        """This label drawn at ``scale`` (pt per unit), its origin moved by (dx, dy) pt."""
        return Label(self.x * scale + dx, self.y * scale + dy, self.text, self.size * scale,
                     self.anchor, self.fill, self.bold, self.rotate, self.role)

    def __repr__(self):
        return (f"Label({self.x:g}, {self.y:g}, {self.text!r}, {self.size:g}, {self.anchor!r},"
                f" {self.fill!r}, {self.bold}, {self.rotate}, {self.role!r})")


class Figure:
    """A plot whose labels are set outside its SVG (``svg_plot(..., lettering="html")``).

    Attributes
    ----------
    svg : str
        The ``<svg>``, without any ``<text>``.
    width, height : float
        Its size in user units (``height`` includes the legend).
    labels : tuple of Label
        Every label, in SVG user units, in the order the SVG lettering draws them.
    """

    def __init__(self, svg, width, height, labels):
        self.svg, self.width, self.height, self.labels = svg, width, height, labels

    def text(self):
        """Every label's text, one per line (what the plot says, for checks)."""
        return "\n".join(lab.text for lab in self.labels)

    def placed(self, width_pt, left_pt=0.0):
        """The labels in pt, for the image drawn ``width_pt`` wide at ``left_pt``."""
        return [lab.moved(width_pt / self.width, left_pt) for lab in self.labels]


def row_html(figs, width_pt, gap_pt):
    """HTML labels of plots drawn side by side, each ``width_pt`` wide, ``gap_pt`` apart.

    For a container (``position: relative``) whose top-left corner is the first image's.
    Returns Markup (:func:`lettering_html`).
    """
    labels = []
    for i, f in enumerate(figs):
        labels += f.placed(width_pt, i * (width_pt + gap_pt))
    return lettering_html(labels, len(figs) * (width_pt + gap_pt))


_METRICS = {}


def font_metrics(bold=False):
    """(advance widths by character, ascent, descent) of the certificate's sans face, in em.

    Read from the bundled DejaVu Sans (``templates/fonts``), the face the certificate's
    stylesheet declares as CertSans; ascent and descent are the hhea values Pango uses
    for the line box.
    """
    if bold not in _METRICS:
        from fontTools.ttLib import TTFont

        from .cert_render import TEMPLATES

        f = TTFont(TEMPLATES / "fonts" / ("DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"),
                   lazy=True)
        upm = f["head"].unitsPerEm
        hmtx = f["hmtx"].metrics
        adv = {chr(u): hmtx[g][0] / upm for u, g in f.getBestCmap().items()}
        _METRICS[bold] = (adv, f["hhea"].ascent / upm, -f["hhea"].descent / upm)
        f.close()
    return _METRICS[bold]


#: the spaces that place the labels of one line: U+0020 and U+2002–U+200A (not U+2008,
#: as wide as U+0020); their advances differ between the regular and the bold face
SPACES = " \u2002\u2003\u2004\u2005\u2006\u2007\u2009\u200a"
_SPACE_TABLES = {}


def _space_table(bold):
    """[the fewest :data:`SPACES` closest to w] for every width w from 0 to 2 em, in 1/2048
    em (the exact sums first, by dynamic programming; then the nearest of them: the
    smaller distance, then fewer characters, then the narrower)."""
    if bold not in _SPACE_TABLES:
        adv = font_metrics(bold)[0]
        units = sorted({round(adv[c] * 2048): c for c in SPACES}.items())
        exact = {0: ""}
        for w in range(1, 4097):
            cands = [exact[w - u] + c for u, c in units if w - u in exact]
            if cands:
                exact[w] = min(cands, key=lambda s: (len(s), s))
        sums = sorted(exact)
        nearest, j = [], 0
        for w in range(4097):
            while j + 1 < len(sums) and sums[j + 1] <= w:
                j += 1
            near = [sums[j]] + ([sums[j + 1]] if j + 1 < len(sums) else [])
            k = min(near, key=lambda k: (abs(k - w), len(exact[k]), k))
            nearest.append((exact[k], k))
        _SPACE_TABLES[bold] = nearest
    return _SPACE_TABLES[bold]


def spaces(width_em, bold=False):
    """A run of Unicode spaces of the certificate's sans face about ``width_em`` em wide.

    Returns ``(text, actual_em)``: the closest width the space characters make (the
    fewest characters among equals): within 0.005 em from 1 em up, 0.016 em from 0.3 em,
    0.05 em below (at the plots' 6.25–6.9 pt: 0.03, 0.11 and 0.34 pt).
    """
    table = _space_table(bold)
    em = round(font_metrics(bold)[0]["\u2003"] * 2048)
    target = max(0, round(width_em * 2048))
    n_em = max(0, (target - em) // em)
    text, w = table[target - em * n_em]
    return "\u2003" * n_em + text, (em * n_em + w) / 2048


def text_width_em(s, bold=False):
    """Advance width of ``s`` in em without kerning (as WeasyPrint's SVG text and the
    ``.pl`` blocks, ``font-kerning: none``, set it); None if a character is not in the face."""
    adv = font_metrics(bold)[0]
    try:
        return sum(adv[c] for c in s)
    except KeyError:
        return None


_SHIFT = {"start": 0.0, "middle": 0.5, "end": 1.0}   # of the width, left of the anchor


def _rows(group):
    """Labels of one style (in pt) as lines: [(anchor, x, y, text)].

    Labels on one baseline become one line starting at the leftmost one's left edge,
    the gaps filled with :func:`spaces`, when every width is known and no two touch;
    then lines starting at different x (each alone on its baseline) are padded with
    spaces to the leftmost start, so that they can share a block.
    """
    bold, size = group[0].bold, group[0].size
    by_y = {}
    for lab in group:
        by_y.setdefault(lab.y, []).append(lab)
    out = []
    for y, row in by_y.items():
        widths = [text_width_em(lab.text, bold) for lab in row]
        lefts = None if None in widths else \
            [lab.x / size - w * _SHIFT[lab.anchor] for lab, w in zip(row, widths)]
        order = sorted(range(len(row)), key=lambda i: lefts[i]) if lefts else []
        if len(row) == 1 or not lefts or any(
                lefts[b] <= lefts[a] + widths[a] for a, b in zip(order, order[1:])):
            out += [(lab.anchor, lab.x, y, lab.text) for lab in row]
            continue
        parts, cursor = [row[order[0]].text], lefts[order[0]] + widths[order[0]]
        for i in order[1:]:
            fill, actual = spaces(lefts[i] - cursor, bold)
            parts += [fill, row[i].text]
            cursor += actual + widths[i]
        out.append(("start", lefts[order[0]] * size, y, "".join(parts)))
    starts, n_at = [], {}
    for r in out:
        n_at[r[2]] = n_at.get(r[2], 0) + 1
    for anchor, x, y, text in out:
        w = text_width_em(text, bold) if anchor != "start" and n_at[y] == 1 else 0.0
        starts.append(None if w is None or n_at[y] > 1 else x / size - w * _SHIFT[anchor])
    known = [x for x in starts if x is not None]
    if len(known) > 1:
        x0 = min(known)
        out = [r if x is None else ("start", x0 * size, r[2], spaces(x - x0, bold)[0] + r[3])
               for r, x in zip(out, starts)]
    return out


def lettering_html(labels, width):
    """HTML blocks for ``labels`` (lengths in pt) in a box ``width`` pt wide.

    Per style (size, weight, colour, anchor, rotation): labels on one baseline become
    one line (:func:`_rows`); lines at one x and one anchor with evenly spaced baselines
    become the lines of one block, its line height their pitch; any other line is a
    block of its own.  Returns ``markupsafe.Markup`` of ``<div class="pl">``, absolutely
    positioned (the container's top-left corner is the origin).
    """
    from markupsafe import Markup, escape

    blocks = []

    def block(anchor, x, y_first, lines, size, fill, bold, pitch=None, rotate=0):
        _, asc, desc = font_metrics(bold)
        lh = pitch if pitch else (asc + desc) * size
        top = y_first - ((lh - (asc + desc) * size) / 2 + asc * size)
        if anchor == "start":
            left, w = x, max(width - x, 1.0)
        elif anchor == "end":
            left, w = x - width, width
        else:                      # wide enough for any label, centred on the anchor
            left, w = x - width, 2 * width
        style = [f"left:{left:.2f}pt", f"top:{top:.2f}pt", f"width:{w:.2f}pt",
                 f"font-size:{size:.3f}pt", f"line-height:{lh:.3f}pt"]
        if anchor != "start":
            style.append("text-align:" + ("right" if anchor == "end" else "center"))
        if fill:
            style.append(f"color:{fill}")
        if bold:
            style.append("font-weight:bold")
        if rotate:
            style.append(f"transform:rotate({rotate:g}deg);transform-origin:"
                         f"{x - left:.2f}pt {y_first - top:.2f}pt")
        blocks.append(Markup('<div class="pl" style="{}">{}</div>').format(
            ";".join(style), Markup("\n").join(escape(t) for t in lines)))

    def runs(lines):
        """Consecutive (position, text) with one pitch: [(first position, pitch, texts)]."""
        out, run = [], [lines[0]]
        for p, t in lines[1:] + [(None, None)]:
            if p is not None and abs(p - run[-1][0]) > 1e-6 and (
                    len(run) == 1 or abs(abs(p - run[-1][0]) - abs(run[1][0] - run[0][0])) < 1e-6):
                run.append((p, t))
                continue
            out.append((run[0][0], abs(run[1][0] - run[0][0]) if len(run) > 1 else None,
                        [t_ for _, t_ in run]))
            run = [(p, t)]
        return out

    groups = {}
    for lab in labels:
        kind = "rotated" if lab.rotate else ("rows" if lab.role in ROW_ROLES else "cols")
        groups.setdefault((kind, lab.role if kind == "rows" else "", lab.size, lab.bold,
                           lab.fill, lab.rotate), []).append(lab)
    for (kind, _, size, bold, fill, rotate), group in groups.items():
        if kind == "rotated":
            # one block each: the lines of a turned block would stack down the page
            # before the turn (a row's two y-axis labels are 260 pt apart), and a block
            # reaching below the page is split onto the next one
            for lab in group:
                block(lab.anchor, lab.x, lab.y, [lab.text], size, fill, bold, rotate=rotate)
            continue
        lines = _rows(group) if kind == "rows" else \
            [(lab.anchor, lab.x, lab.y, lab.text) for lab in group]
        cols = {}
        for anchor, x, y, t in lines:
            cols.setdefault((anchor, round(x, 6)), []).append((y, t))
        for (anchor, x), col in cols.items():
            for y, pitch, texts in runs(sorted(col)):
                block(anchor, x, y, texts, size, fill, bold, pitch)
    return Markup("").join(blocks)
