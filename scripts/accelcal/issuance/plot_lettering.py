"""Plot lettering as HTML (the certificate): labels set as a few blocks over the SVG.

WeasyPrint lays out SVG text one letter at a time (a Pango layout per letter, ≈ 60 µs a
letter, ≈ 150 µs a <text>), HTML text a line at a time (≈ 0.2 ms a line, ≈ 2 µs a
glyph), but every HTML box costs ≈ 0.8 ms.  So the labels of a row of plots are set as
few blocks positioned over the images (:func:`lettering_html`); lengths in pt, font
metrics in em of the bundled DejaVu Sans (docs/certificates.md).
"""
from __future__ import annotations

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
        """This label drawn at ``scale`` (pt per unit), its origin moved by (dx, dy) pt.

        Parameters
        ----------
        scale : float
            pt per unit of the label's coordinates.
        dx, dy : float
            Shift of the origin, pt.

        Returns
        -------
        Label
            A new label.
        """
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
        """Every label's text, one per line (what the plot says, for checks).

        Returns
        -------
        str
            The labels' texts.
        """
        return "\n".join(lab.text for lab in self.labels)

    def placed(self, width_pt, left_pt=0.0):
        """The labels in pt, for the image drawn ``width_pt`` wide at ``left_pt``.

        Parameters
        ----------
        width_pt : float
            Width the image is drawn at, pt.
        left_pt : float
            Its left edge, pt.

        Returns
        -------
        list of Label
            The labels in pt.
        """
        return [lab.moved(width_pt / self.width, left_pt) for lab in self.labels]


def row_html(figs, width_pt, gap_pt):
    """HTML labels of plots drawn side by side, each ``width_pt`` wide, ``gap_pt`` apart.

    For a container (``position: relative``) whose top-left corner is the first image's.
    Returns Markup (:func:`lettering_html`).

    Returns
    -------
    markupsafe.Markup
        The HTML labels.

    Parameters
    ----------
    figs : list of Figure
        The plots, left to right.
    width_pt : float
        Width of each image, pt.
    gap_pt : float
        Gap between images, pt.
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

    Returns
    -------
    (dict, float, float)
        Advance widths {character: em}, ascent and descent, em.

    Parameters
    ----------
    bold : bool
        The bold face.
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

    Returns
    -------
    (str, float)
        The spaces and their width, em.

    Parameters
    ----------
    width_em : float
        Wanted width, em.
    bold : bool
        The bold face.
    """
    table = _space_table(bold)
    em = round(font_metrics(bold)[0]["\u2003"] * 2048)
    target = max(0, round(width_em * 2048))
    n_em = max(0, (target - em) // em)
    text, w = table[target - em * n_em]
    return "\u2003" * n_em + text, (em * n_em + w) / 2048


def text_width_em(s, bold=False):
    """Advance width of ``s`` in em without kerning (as WeasyPrint's SVG text and the
    ``.pl`` blocks, ``font-kerning: none``, set it); None if a character is not in the face.

    Returns
    -------
    float or None
        Width, em.

    Parameters
    ----------
    s : str
        Text.
    bold : bool
        The bold face.
    """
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

    Returns
    -------
    markupsafe.Markup
        The HTML blocks.

    Parameters
    ----------
    labels : list of Label
        Labels in pt.
    width : float
        Width of the box, pt.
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
