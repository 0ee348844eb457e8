"""The certificate's plot lettering: HTML blocks over a text-free SVG (lettering_html).

The reference is the same plot lettered in SVG (every label a ``<text>``), rendered by
WeasyPrint's SVG engine from the labels' anchors: each word of the SVG-lettered render
must be in the HTML-lettered one at the same place (pdftotext word boxes), and the tick
labels must sit on the grid lines read from the SVG itself.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from html import unescape
from pathlib import Path

import numpy as np
import pytest
import yaml
from _shared import suite_config

from accelcal import simulate
from accelcal.issuance import cert_plots, cert_render, plot_lettering, plots
from accelcal.run.serial import measure

ROOT = Path(__file__).resolve().parents[1]
SVG_NS = "{http://www.w3.org/2000/svg}"
TOL_PT = 0.5                   # positions as the SVG text's, within this
PAGE_LEFT_PT = 15 / 25.4 * 72  # the certificate's left page margin (certificate.css)

needs_pdftotext = pytest.mark.skipif(shutil.which("pdftotext") is None and not os.environ.get("CI"),
                                     reason="pdftotext (poppler-utils) not installed")

rng = np.random.default_rng(7)
T = np.linspace(-60, 60, 7)
TAU = np.logspace(0, 3, 12)
CASES = {
    # one series, no title, negative and positive x ticks
    "one series": [dict(series=[{"x": T, "y": 1.3 + 1e-3 * T, "label": "hinge fit"}],
                        xlabel="ΔT = T − T₀, °C", ylabel="scale factor K₁, mA/g")],
    # log axes with error bars, long legend entries (one column), a title
    "log axes": [dict(series=[{"x": TAU, "y": 1e-6 * np.logspace(0, -1, 12),
                               "style": "both", "label": "overlapping ADEV, 68 % intervals"},
                              {"x": TAU, "y": 2e-6 / np.sqrt(TAU),
                               "dash": True, "label": "white noise N/√τ, N = 5.00 µg/√Hz"}],
                      xlabel="averaging time τ, s", ylabel="Allan deviation, g",
                      title="Allan deviation of launch 2", logx=True, logy=True,
                      errorbars=[(10.0, 5e-7, 1.2e-6), (100.0, 4e-7, 1e-6)])],
    # right-hand axis, three legend entries, next to a plot of another shape
    "right axis, two plots": [
        dict(series=[{"x": np.linspace(0, 6, 200), "y": rng.normal(0, 10, 200), "label": "bias"},
                     {"x": [0, 6], "y": [-3, 5], "label": "drift line, γD = 1.33 µg/h"},
                     {"x": np.linspace(0, 6, 30), "y": 20 + 0.01 * rng.normal(size=30),
                      "axis": 2, "label": "temperature (right axis)"}],
             xlabel="time in launch, h", ylabel="bias − 3.9809 mg, µg",
             title="longest stability launch (launch 5)", y2label="temperature, °C"),
        dict(series=[{"x": T, "y": 0.002 - 4e-5 * T, "label": "hinge fit"},
                     {"x": T[::2], "y": 0.002 - 4e-5 * T[::2], "style": "points",
                      "label": "runs, mount OA"},
                     {"x": T[1::2], "y": 0.002 - 4e-5 * T[1::2], "style": "points",
                      "label": "runs, mount PA"}],
             xlabel="ΔT = T − T₀, °C", ylabel="bias k₀, mg",
             title="k₀: λT1 = -39, λT2 = -45 µg/°C; hT = 301 µg")],
}


def _svg_texts(svg):
    """(text, x, y, anchor) of every <text> of an SVG, parsed from its XML."""
    out = []
    for t in ET.fromstring(svg).iter(SVG_NS + "text"):
        m = re.match(r"translate\(([-\d.]+),([-\d.]+)\)", t.get("transform", ""))
        x, y = (float(m[1]), float(m[2])) if m else (float(t.get("x")), float(t.get("y")))
        out.append((t.text, x, y, t.get("text-anchor", "start")))
    return out


def _row_pdf(figs_svg, figs_html):
    """PDF of one row of plots (the certificate's stylesheet) lettered in SVG or as HTML."""
    assets, imgs = {}, []
    for svg in figs_svg if figs_html is None else [f.svg for f in figs_html]:
        name, data = cert_render.svg_asset(svg)
        assets[name] = data
        imgs.append(f'<img class="plot" src="{cert_render.GENERATED}/{name}" alt="plot">')
    labels = "" if figs_html is None else cert_plots.plot_images(figs_html)["labels"]
    html = f'<html><body><div class="plots">{"".join(imgs)}{labels}</div></body></html>'
    return cert_render.html_to_pdf(html, variant=None, assets=assets)


TOP_PT = 20 / 25.4 * 72       # the certificate's top page margin: the margin boxes above
BOTTOM_PT = 842 - 19 / 25.4 * 72 - 2   # and below (header, footer) are not the plots'


def _words(pdf, tmp_path):
    """[(word, xMin, yMin, xMax, yMax)] on page 1 between the margin boxes (pdftotext
    -bbox), in pt."""
    p = tmp_path / "w.pdf"
    p.write_bytes(pdf)
    out = subprocess.run(["pdftotext", "-bbox", "-f", "1", "-l", "1", str(p), "-"],
                         capture_output=True, text=True, check=True).stdout
    words = [(unescape(m[5]), *map(float, m.groups()[:4])) for m in re.finditer(
        r'xMin="([-\d.]+)" yMin="([-\d.]+)" xMax="([-\d.]+)" yMax="([-\d.]+)">(.*?)</word>', out)]
    return [w for w in words if TOP_PT < w[2] and w[4] < BOTTOM_PT]


def _match(ref, got):
    """Pair every reference word with the nearest equal word; return the worst distance."""
    pool, worst = list(got), 0.0
    for w in ref:
        same = [g for g in pool if g[0] == w[0]]
        assert same, f"{w[0]!r} is missing from the HTML-lettered plot"
        g = min(same, key=lambda g: max(abs(g[i] - w[i]) for i in range(1, 5)))
        d = max(abs(g[i] - w[i]) for i in range(1, 5))
        assert d <= TOL_PT, f"{w[0]!r} moved by {d:.2f} pt: {w} -> {g}"
        worst = max(worst, d)
        pool.remove(g)
    assert not pool, f"words only in the HTML-lettered plot: {pool}"
    return worst


@needs_pdftotext
@pytest.mark.parametrize("case", list(CASES))
def test_html_lettering_puts_every_label_where_the_svg_text_was(case, tmp_path):
    kw = CASES[case]
    svg = [plots.svg_plot(**k) for k in kw]
    html = [plots.svg_plot(**k, lettering="html") for k in kw]
    ref, got = _words(_row_pdf(svg, None), tmp_path), _words(_row_pdf(None, html), tmp_path)
    # the reference has every label of the SVG (so the comparison covers all of them)
    expected = sorted(w for s in svg for t in _svg_texts(s) for w in t[0].split())
    assert sorted(w[0] for w in ref) == expected
    _match(ref, got)


@needs_pdftotext
def test_tick_labels_sit_on_the_grid_lines(tmp_path):
    """x tick labels centred on their grid line, y tick labels ending 4 units left of the
    frame at the grid lines' pitch; the grid and frame read from the SVG's own paths."""
    kw = CASES["right axis, two plots"]
    figs = [plots.svg_plot(**k, lettering="html") for k in kw]
    words = _words(_row_pdf(None, figs), tmp_path)
    # where the stylesheet draws the images (not the constants the labels are placed with)
    css = (ROOT / "templates" / "certificate.css").read_text()
    width = float(re.search(r"img\.plot \{ width: ([\d.]+)pt", css)[1])
    gap = float(re.search(r"img\.plot \+ img\.plot \{ margin-left: ([\d.]+)pt", css)[1])
    for i, (k, f) in enumerate(zip(kw, figs)):
        scale = width / f.width
        left = PAGE_LEFT_PT + i * (width + gap)
        root = ET.fromstring(f.svg)
        assert root.find(SVG_NS + "text") is None            # no SVG text left
        frame = root.find(SVG_NS + "rect")
        fx, fy = float(frame.get("x")), float(frame.get("y"))
        fh = float(frame.get("height"))
        grid = root.find(SVG_NS + "path").get("d")
        gx = [float(v) for v in re.findall(r"M([-\d.]+),[-\d.]+V", grid)]
        gy = [float(v) for v in re.findall(r"M[-\d.]+,([-\d.]+)H", grid)]
        ref = plots.svg_plot(**k)
        xt = [t for t in _svg_texts(ref) if t[3] == "middle" and abs(t[2] - (fy + fh + 14)) < .01]
        yt = [t for t in _svg_texts(ref) if t[3] == "end"]
        assert len(xt) == len(gx) >= 3 and len(yt) == len(gy) >= 3
        bottom = max(w[4] for w in words if w[0] == xt[0][0] and left <= w[1] < left + width)
        for (lab, *_), X in zip(xt, gx):
            w = min((w for w in words if w[0] == lab and abs(w[4] - bottom) < 1),
                    key=lambda w: abs((w[1] + w[3]) / 2 - (left + X * scale)))
            assert abs((w[1] + w[3]) / 2 - (left + X * scale)) <= TOL_PT, (lab, w, X)
        ys = []
        for (lab, *_), Y in zip(yt, gy):
            w = min((w for w in words if w[0] == lab and left <= w[3] <= left + fx * scale),
                    key=lambda w: abs((w[2] + w[4]) / 2 - (left + 0 + Y * scale)))
            assert abs(w[3] - (left + (fx - 4) * scale)) <= TOL_PT, (lab, w)
            ys.append((w[2] + w[4]) / 2)
        pitch = np.diff(ys)
        assert np.allclose(pitch, np.diff(gy) * scale, atol=TOL_PT), (pitch, np.diff(gy))


def test_html_figure_is_the_svg_plot_without_its_text():
    """Same drawing (byte for byte, less the <text> lines), and the same labels in order."""
    for kw in [k for ks in CASES.values() for k in ks]:
        svg = plots.svg_plot(**kw)
        fig = plots.svg_plot(**kw, lettering="html")
        assert fig.svg == "\n".join(ln for ln in svg.split("\n") if not ln.startswith("<text"))
        ref = _svg_texts(svg)
        assert [lab.text for lab in fig.labels] == [t[0] for t in ref]
        assert [v for lab in fig.labels for v in (lab.x, lab.y)] == pytest.approx(
            [v for t in ref for v in t[1:3]], abs=0.051)         # the SVG rounds to 0.1
        assert [lab.anchor for lab in fig.labels] == [t[3] for t in ref]
    with pytest.raises(ValueError):
        plots.svg_plot(**CASES["one series"][0], lettering="png")


def test_spaces_have_the_width_asked_for():
    """The advance of the spaces (read here from the font's hmtx) is the width asked for."""
    from fontTools.ttLib import TTFont

    for bold, face in ((False, "DejaVuSans.ttf"), (True, "DejaVuSans-Bold.ttf")):
        f = TTFont(ROOT / "templates" / "fonts" / face)
        cmap, hmtx, upm = f.getBestCmap(), f["hmtx"].metrics, f["head"].unitsPerEm
        for em in np.arange(0.05, 30.0, 0.0371):
            s, actual = plot_lettering.spaces(em, bold)
            assert (s or em < 0.1) and all(c.isspace() for c in s), repr(s)
            width = sum(hmtx[cmap[ord(c)]][0] for c in s) / upm
            assert width == pytest.approx(actual, abs=1e-12)
            bound = 0.005 if em >= 1 else 0.016 if em >= 0.3 else 0.05   # as documented
            assert abs(width - em) <= bound, (em, width, s)
        assert plot_lettering.spaces(0.0, bold) == ("", 0.0)


def test_labels_with_a_glyph_outside_the_font_get_blocks_of_their_own():
    """Without a known advance a label is never placed by spaces: it keeps its anchor."""
    labs = [plot_lettering.Label(100, 50, "10", 6, "middle", role="xtick"),
            # 一: not in DejaVu
            plot_lettering.Label(150, 50, "2\u4e00", 6, "middle", role="xtick"),
            plot_lettering.Label(200, 50, "30", 6, "middle", role="xtick")]
    assert plot_lettering.text_width_em("2\u4e00") is None
    html = str(plot_lettering.lettering_html(labs, 300))
    blocks = re.findall(r'<div class="pl" style="([^"]*)">([^<]*)</div>', html)
    assert sorted(t for _, t in blocks) == ["10", "2\u4e00", "30"]
    assert all("text-align:center" in s for s, _ in blocks)
    # with known glyphs the three make one line
    labs[1] = plot_lettering.Label(150, 50, "20", 6, "middle", role="xtick")
    blocks = re.findall(r'<div class="pl"[^>]*>([^<]*)</div>',
                        str(plot_lettering.lettering_html(labs, 300)))
    assert len(blocks) == 1 and re.split(r"\s+", blocks[0]) == ["10", "20", "30"]


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    d = tmp_path_factory.mktemp("lettering")
    simulate.write_lot(d, "LLET", 1, seed=3, stand={"launches_s": [300, 300, 900], "ramp": True})
    meta = yaml.safe_load((d / "LLET" / "lot.yaml").read_text())
    cfg = suite_config()
    return measure(d / "LLET", meta, meta["serials"][0], cfg)


@needs_pdftotext
def test_certificate_plots_keep_every_label_in_place(record, tmp_path):
    """The certificate's own plots (temperature and stability rows) against their SVG text."""
    for make in (cert_plots.temperature_plots, cert_plots.stability_plots):
        svg, html = make(record, "svg"), make(record)
        assert len(svg) == len(html) == 2
        ref = _words(_row_pdf(svg, None), tmp_path)
        got = _words(_row_pdf(None, html), tmp_path)
        assert sorted(w[0] for w in ref) == sorted(
            w for s in svg for t in _svg_texts(s) for w in t[0].split())
        _match(ref, got)
        # few boxes: one block per title/tick/axis-label/legend group of the row, not per label
        n_labels = sum(len(f.labels) for f in html)
        n_blocks = str(cert_plots.plot_images(html)["labels"]).count('<div class="pl"')
        assert n_blocks <= 10 < n_labels, (n_blocks, n_labels)


def test_plot_rows_of_the_certificate_template(record):
    """The template puts the images and their labels into the .plots container."""
    row = cert_plots.plot_images(cert_plots.temperature_plots(record))
    assert len(row["images"]) == 2
    assert all(i["src"] == f"{cert_render.GENERATED}/{i['name']}" for i in row["images"])
    assert "<text" not in "".join(i["data"].decode() for i in row["images"])
    assert "hinge fit" in str(row["labels"])
