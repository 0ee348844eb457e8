"""Certificate content (ISO/IEC 17025 §7.8), PDF/A-3b, embedded results.json, safe rendering."""
import copy
import json
import os
import re
import shutil
import subprocess
import zlib
from pathlib import Path

import pytest
import yaml
from _shared import suite_config

from accelcal import simulate
from accelcal.issuance import cert_pdf, cert_render, formatting, nav_block, report
from accelcal.run import issue_job

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}
CUSTOMER = "Navigation Systems <Ltd> & Co"     # markup must come out as text


def load_cfg():
    return suite_config()


def run_lot(base, lot, cfg, n=1, seed=5, customer=None):
    arch = base / "archive"
    truths = simulate.write_lot(arch, lot, n_serials=n, seed=seed, stand=FAST_STAND)
    if customer:
        p = arch / lot / "lot.yaml"
        p.write_text(p.read_text().replace("operator:", f'customer: "{customer}"\noperator:', 1))
    out = base / "results" / lot
    issue_job.run_chunk(arch / lot, out, list(truths), cfg, base / f"{lot}.status.json")
    return out, truths


@pytest.fixture(scope="module")
def issued(tmp_path_factory):
    base = tmp_path_factory.mktemp("cert")
    cfg = load_cfg()
    # the DCC needs the named customer's contact (config dcc.customers)
    cfg["dcc"]["customers"] = {CUSTOMER: {"email": "qa@nav.example.org", "city": "Lviv",
                                          "country_code": "UA"}}
    out, truths = run_lot(base, "LC-1", cfg, customer=CUSTOMER)
    s = next(iter(truths))
    pdf = (out / s / "certificate.pdf").read_bytes()
    res_bytes = (out / s / "results.json").read_bytes()
    return {"cfg": cfg, "pdf": pdf, "res_bytes": res_bytes, "res": json.loads(res_bytes),
            "pages": cert_pdf.pdf_page_texts(pdf), "serial": s, "out": out}


def flat(text):
    return re.sub(r"\s+", " ", text)


def test_id_and_page_x_of_y_on_every_page(issued):
    pages = issued["pages"]
    cid = issued["res"]["certificate_id"]
    assert len(pages) >= 2
    for i, t in enumerate(pages, 1):
        t = flat(t)
        assert cid in t, f"certificate id missing on page {i}"
        assert f"Page {i} of {len(pages)}" in t, f"page numbering missing on page {i}"
        assert "relate only to the item calibrated" in t
        assert "not be reproduced except in full" in t


def test_end_mark_only_on_the_last_page(issued):
    pages = [flat(t) for t in issued["pages"]]
    mark = f"End of calibration certificate {issued['res']['certificate_id']}"
    assert mark in pages[-1]
    assert not any(mark in t for t in pages[:-1])


def test_required_content_is_on_the_certificate(issued):
    """§7.8.2.1 / §7.8.4.1 items, taken from config, lot.yaml and results, not from the code."""
    cfg, res = issued["cfg"], issued["res"]
    text = flat(" ".join(issued["pages"]))
    meta = yaml.safe_load((issued["out"].parents[1] / "archive" / "LC-1" / "lot.yaml")
                          .read_text())
    lab = cfg["laboratory"]
    for needle in ("CALIBRATION CERTIFICATE", lab["name"], lab["address"],
                   lab["authoriser"]["name"], lab["authoriser"]["role"], CUSTOMER,
                   res["serial"], res["lot"], res["product"], str(meta["test_date"]),
                   "Date of issue", "8-point tumble", "Measurement and environmental conditions",
                   "Statement of conformity", "Metrological traceability",
                   "coverage factor", res["provenance"]["software_version"],
                   res["provenance"]["config_sha256"], meta["stand"]["id"],
                   str(meta["stand"]["g_local_m_s2"]),
                   # the budget section (tables built on the report side, formatting.py)
                   "Uncertainty budget", "combined standard uncertainty u"):
        assert needle in text, needle
    assert flat(cfg["decision_rule"]["statement"]) in text
    for e in meta["stand"]["equipment"]:
        assert f"{e['model']} {e['serial']} {e['calibration_due']}" in text, e
    # every input file hash is listed
    for f in res["provenance"]["inputs"]:
        assert f["sha256"] in text.replace(" ", "")
    # every coefficient of results.json appears in the results tables
    for k in res["coefficients"]:
        assert re.search(rf"\b{re.escape(k)}\b", text), k


def test_results_json_keeps_what_the_page_leaves_out(issued):
    """Per-position residuals and the budget of every coefficient are in results.json."""
    res = issued["res"]
    for p in res["per_temperature"]:
        r = p["position_residuals_mA"]
        assert len(r) == 9
        # least-squares residuals are orthogonal to the constant column of the design
        assert abs(sum(r)) <= 1e-9 * 9 * max(p["rms_residual_mA"], 1e-15)
        assert max(abs(x) for x in r) <= 3.0 * p["rms_residual_mA"] + 1e-15
    sl = res["stability_launches"]      # k0L = tP * sample std of the launch means
    m = sl["launch_means_g"]
    mean = sum(m) / len(m)
    sd = (sum((x - mean) ** 2 for x in m) / (len(m) - 1)) ** 0.5
    assert res["coefficients"]["k0L"]["value"] == pytest.approx(
        issued["cfg"]["random"]["tP"] * sd, rel=1e-9)
    ub = res["uncertainty_budget"]
    assert int(ub["seed"]) >= 0 and ub["draws"] >= 1000
    with_U = {k for k, e in res["coefficients"].items() if e.get("U") is not None}
    assert with_U <= set(ub["coefficients"])
    for k in with_U:
        b, e = ub["coefficients"][k], res["coefficients"][k]
        assert b["unit"] == e["unit"]
        assert e["U"] == pytest.approx(e["k"] * b["u"], rel=1e-12), k
        if b["u_first_order"] is not None:   # Monte Carlo keys: sources add in quadrature
            rss = sum(x["u"] ** 2 for x in b["sources"]) ** 0.5
            assert rss == pytest.approx(b["u"], rel=0.03), k


def test_results_json_is_embedded_as_associated_data_file(issued):
    att = cert_pdf.pdf_attachments(issued["pdf"])
    assert set(att) == {"results.json", "certificate.dcc.xml"}
    data, rel = att["results.json"]
    assert data == issued["res_bytes"]            # byte for byte the file beside the PDF
    assert rel == "Data"
    assert cert_pdf.pdf_catalog_af(issued["pdf"]) == ["results.json", "certificate.dcc.xml"]


def test_pdfa3b_is_declared(issued):
    assert cert_pdf.pdfa_identification(issued["pdf"]) == ("3", "B")
    xmp = cert_pdf.pdf_xmp(issued["pdf"])
    assert issued["res"]["certificate_id"] in xmp          # dc:title
    import io

    from pypdf import PdfReader
    root = PdfReader(io.BytesIO(issued["pdf"])).trailer["/Root"]
    assert "/OutputIntents" in root                        # PDF/A needs an output intent


def test_pdf_dates_are_the_issue_date_not_the_clock(issued):
    """issue_date null in config: the lot's test date is the issue date, in every PDF date."""
    import io

    from pypdf import PdfReader
    assert issued["cfg"]["certificate"]["issue_date"] is None
    meta = yaml.safe_load((issued["out"].parents[1] / "archive" / "LC-1" / "lot.yaml")
                          .read_text())
    stamp = "D:" + str(meta["test_date"]).replace("-", "")
    info = PdfReader(io.BytesIO(issued["pdf"])).metadata
    assert info["/CreationDate"].startswith(stamp) and info["/ModDate"].startswith(stamp)
    assert f"Date of issue {meta['test_date']}" in flat(issued["pages"][0])


def test_customer_text_is_escaped_not_markup(issued):
    res = issued["res"]
    ctx = _ctx_stub(res, issued["cfg"])
    ctx["meta"]["customer"] = CUSTOMER
    html = cert_render.render_certificate(ctx)
    assert "Navigation Systems &lt;Ltd&gt; &amp; Co" in html and "<Ltd>" not in html
    assert CUSTOMER in flat(" ".join(issued["pages"]))   # shown literally in the PDF


def test_nav_block_has_every_coefficient_and_a_valid_crc(issued):
    res = issued["res"]
    block = nav_block.nav_block(res)
    lines = block.splitlines()
    body, last = lines[:-1], lines[-1]
    crc = int(last.split("=")[1].strip(), 16)
    assert crc == zlib.crc32("\n".join(body).encode()) & 0xFFFFFFFF
    vals = {ln.split("=")[0].strip(): ln.split("=")[1].split("#")[0].strip()
            for ln in body if not ln.startswith("#")}
    for k, e in res["coefficients"].items():
        assert vals[k] == ("null" if e["value"] is None else repr(e["value"]))
        assert float(vals[k]) == e["value"] if e["value"] is not None else True
    # a corrupted value no longer matches the CRC
    bad = "\n".join(body).replace(vals["K1"], vals["K1"][:-1] + ("1" if vals["K1"][-1] != "1"
                                                                  else "2"))
    assert zlib.crc32(bad.encode()) & 0xFFFFFFFF != crc


def _nav_boxes(html):
    """(box of the coefficient block, [[(text, line box)] of each column]), laid out."""
    wp, css, fonts = cert_render._weasy()
    doc = wp.HTML(string=html, base_url=cert_render.TEMPLATES.as_uri() + "/",
                  url_fetcher=cert_render._fetcher()).render(stylesheets=[css],
                                                             font_config=fonts)
    for page in doc.pages:
        for box in page._page_box.descendants():
            if getattr(box, "element_tag", None) == "div" and \
                    "nav" in (box.element.get("class") or "").split():
                cols = [[(" ".join(getattr(t, "text", "") for t in d.descendants()), d)
                         for d in pre.descendants() if type(d).__name__ == "LineBox"]
                        for pre in box.children
                        if getattr(pre, "element_tag", None) == "pre"]
                return box, cols
    raise AssertionError("no coefficient block")


@pytest.mark.parametrize("serial", ["AL15-00001", "S" * 40 + "-" + "9" * 40, "T" * 90])
def test_printed_coefficient_block_keeps_every_line_in_its_box(issued, serial):
    """The two columns are filled in order to a fixed height (nav_block.nav_columns): a
    wrapped comment line (long lot or serial names) must not push the CRC line out of the
    box, the right column starts right of the left one, and read column by column the
    printed lines are the block's lines in order (what a copy from the PDF gives)."""
    res = copy.deepcopy(issued["res"])
    res["serial"] = serial
    block = nav_block.nav_block(res)
    ctx = _ctx_stub(res, issued["cfg"])
    ctx.update(nav=nav_block.nav_columns(block))
    box, cols = _nav_boxes(cert_render.render_certificate(ctx))
    assert len(cols) == 2 and all(cols)
    x1 = box.content_box_x() + box.width + 0.5
    y1 = box.content_box_y() + box.height + 0.5
    assert any("crc32" in t for t, _ in cols[1])
    for text, ln in cols[0] + cols[1]:
        assert ln.position_x + ln.width <= x1 and ln.position_y + ln.height <= y1, text
        assert ln.position_y >= box.content_box_y() - 0.5, text
    right_x = min(ln.position_x for _, ln in cols[1])
    assert all(ln.position_x + ln.width <= right_x for _, ln in cols[0])
    assert min(ln.position_y for _, ln in cols[1]) == pytest.approx(
        min(ln.position_y for _, ln in cols[0]))
    printed = "".join(t for t, _ in cols[0] + cols[1]).replace(" ", "")
    assert printed == block.replace("\n", "").replace(" ", "")


@pytest.mark.parametrize("n_lines", [1, 2, 7, 33])
def test_nav_columns_split_in_order_and_hold_every_row(n_lines):
    long = "# " + "x" * 130                       # wraps to 3 rows of a column
    lines = [long] + [f"k{i:<15} = {i}" for i in range(n_lines - 1)]
    block = "\n".join(lines)
    nav = nav_block.nav_columns(block)
    left = nav["left"].split("\n") if nav["left"] else []
    right = nav["right"].split("\n") if nav["right"] else []
    assert left + right == lines                    # in order, no line split or lost
    rows = [sum(-(-len(x) // nav_block.NAV_CHARS_PER_LINE) for x in col) for col in (left, right)]
    assert max(rows) <= nav["rows"]                 # the box is tall enough for either
    est = [-(-len(x) // nav_block.NAV_CHARS_PER_LINE) + (len(x) > nav_block.NAV_CHARS_PER_LINE)
           for x in lines]                          # rows a line may take (+1 where it wraps)
    assert nav["rows"] <= -(-sum(est) // 2) + max(est)   # and not much taller than half
    assert left


needs_pdftoppm = pytest.mark.skipif(shutil.which("pdftoppm") is None and not os.environ.get("CI"),
                                    reason="pdftoppm (poppler-utils) not installed")


@needs_pdftoppm
def test_two_block_coefficient_columns_draw_what_css_columns_drew(tmp_path):
    """The block's two columns are two ``pre`` side by side (cheaper to lay out than CSS
    columns): at 300 dpi every pixel is the one of the CSS multi-column box of that height
    (column gap 6 mm, 0.4 pt rule) that the certificate used before."""
    from PIL import Image, ImageChops

    lines = [f"{'key%02d' % i:<17}= {1.0 / (i + 3)!r:<24} # mA/g" for i in range(33)]
    nav = nav_block.nav_columns("\n".join(lines))
    h = "%.2f" % (nav["rows"] * 1.2 * 6.4)
    page = ('<html><head><meta charset="utf-8"></head><body>'
            '<div style="width: 160mm">{}</div></body></html>')
    columns = ('<pre style="font-family: CertMono, monospace; font-size: 6.4pt; line-height: '
               '1.2; background: #f6f6f6; border: 0.4pt solid #ccc; padding: 2mm; white-space: '
               'pre-wrap; margin: 0; columns: 2; column-fill: auto; column-gap: 6mm; '
               'column-rule: 0.4pt solid #ccc; box-sizing: content-box; overflow-wrap: anywhere; '
               f'height: {h}pt">' + "\n".join(lines) + "</pre>")
    blocks = (f'<div class="nav" style="height: {h}pt"><pre class="nav">{nav["left"]}</pre>'
              f'<pre class="nav" style="margin-top: -{h}pt">{nav["right"]}</pre></div>')
    imgs = []
    for name, body in (("columns", columns), ("blocks", blocks)):
        pdf = tmp_path / f"{name}.pdf"
        pdf.write_bytes(cert_render.html_to_pdf(page.format(body), variant=None))
        subprocess.run(["pdftoppm", "-r", "300", "-png", "-singlefile", str(pdf),
                        str(tmp_path / name)], check=True)
        imgs.append(Image.open(tmp_path / f"{name}.png").convert("RGB"))
    assert imgs[0].size == imgs[1].size
    assert ImageChops.difference(*imgs).getbbox() is None       # not one pixel differs
    # control: the comparison sees a shift of the right column by 0.5 pt
    shifted = blocks.replace(f"margin-top: -{h}pt", f"margin-top: -{float(h) - 0.5:.2f}pt")
    pdf = tmp_path / "shifted.pdf"
    pdf.write_bytes(cert_render.html_to_pdf(page.format(shifted), variant=None))
    subprocess.run(["pdftoppm", "-r", "300", "-png", "-singlefile", str(pdf),
                    str(tmp_path / "shifted")], check=True)
    img = Image.open(tmp_path / "shifted.png").convert("RGB")
    assert ImageChops.difference(imgs[0], img).getbbox() is not None


def test_superseding_certificate_names_the_replaced_one(issued):
    """A revision-2 certificate states which certificate it replaces (§7.8.8)."""
    res = copy.deepcopy(issued["res"])
    res.update(certificate_id="CAL/LC-1/X/R2", revision=2, supersedes="CAL/LC-1/X/R1")
    html = cert_render.render_certificate(
        {**_ctx_stub(res, issued["cfg"]), "r": res})
    assert "replaces certificate CAL/LC-1/X/R1" in html
    assert "withdrawn" in html


def _ctx_stub(res, cfg):
    """Minimal template context without re-running the pipeline (plots and runs empty)."""
    meta = {"test_date": "2026-12-01", "operator": "op", "serials": [],
            "stand": {"id": "S", "g_local_m_s2": 9.81, "equipment": []}}
    return {"r": res, "meta": meta, "cfg": cfg, "lab": cfg["laboratory"],
            "issue_date": "2026-12-01", "sense_resistor_ohm": 1000.0,
            "coeff_rows": report.table_rows(res["coefficients"], report.COEFF_ROWS),
            "temp_rows": [], "random_rows": [], "temp_plots": {"images": [], "labels": ""},
            "coeff_k": "2", "temp_k": None, "random_k": None,
            "stab_plots": {"images": [], "labels": ""}, "runs": [], "stab_env": None,
            "n_launches": 0, "notes": [],
            "conformity_rows": report.conformity_rows(res, cfg),
            "conformity_counts": {"total": 0, "pass": 0, "fail": 0, "inconclusive": 0,
                                  "not_assessed": 0},
            "flags": report.flag_rows(res), "k0_range": None, "conv": report.conventions(res),
            "drift": {"lag_s": 120.0, "flag": 1 / 3, "reject": 1.0},
            "overall_verdict": report.overall_verdict(res), "headline": report.headline(res),
            "content_sha256": "0" * 64,
            "nav": nav_block.nav_columns(""), "budget": {}}


def test_fetcher_refuses_network_and_files_outside_templates(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("do not embed")
    for url in ("http://example.com/x.png", "https://example.com/x.css",
                secret.as_uri(), (cert_render.TEMPLATES / ".." / "README.md").resolve().as_uri(),
                "data:text/plain,hello"):
        with pytest.raises(cert_render.FetchRefused):
            cert_render.safe_url_fetcher(url)
    ok = cert_render.safe_url_fetcher((cert_render.TEMPLATES / "certificate.css").as_uri())
    assert b"@page" in ok.read()


def test_html_cannot_pull_files_outside_templates(tmp_path):
    """A stylesheet or attachment link to a local file outside templates/ is not loaded."""
    css = tmp_path / "evil.css"
    css.write_text('p::after { content: "LEAKED-CSS"; }')
    secret = tmp_path / "secret.txt"
    secret.write_text("LEAKED-ATTACHMENT")
    html = (f'<html><head><link rel="stylesheet" href="{css.as_uri()}">'
            f'<link rel="attachment" href="{secret.as_uri()}"></head>'
            '<body><p>x</p></body></html>')
    pdf = cert_render.html_to_pdf(html, variant=None)
    assert "LEAKED" not in " ".join(cert_pdf.pdf_page_texts(pdf))
    assert not any(b"LEAKED" in d for d, _ in cert_pdf.pdf_attachments(pdf).values())


def test_control_same_html_inside_templates_is_loaded(tmp_path):
    """Control for the test above: the mechanism works for an allowed template asset."""
    html = ('<html><body><p>x</p></body></html>')
    att = [{"name": "a.txt", "data": b"INSIDE", "relationship": "Data"}]
    pdf = cert_render.html_to_pdf(html, attachments=att, variant=None)
    assert cert_pdf.pdf_attachments(pdf)["a.txt"][0] == b"INSIDE"


def test_generated_plots_are_served_to_their_render_only():
    """Plots are <img> of in-memory SVG: served while their document renders, never after."""
    svg = ('<svg xmlns="http://www.w3.org/2000/svg" width="200" height="40" '
           'font-family="CertSans"><text x="5" y="20" font-size="12">PLOT-TEXT-42</text></svg>')
    name, data = cert_render.svg_asset(svg)
    assert name == cert_render.svg_asset(svg)[0] and name.endswith(".svg")
    html = f'<html><body><p>x</p><img src="{cert_render.GENERATED}/{name}"></body></html>'
    with_plot = cert_render.html_to_pdf(html, variant=None, assets={name: data})
    assert "PLOT-TEXT-42" in " ".join(cert_pdf.pdf_page_texts(with_plot))
    url = (cert_render.TEMPLATES / cert_render.GENERATED / name).as_uri()
    with pytest.raises(cert_render.FetchRefused):      # the render is over: nothing is served
        cert_render.safe_url_fetcher(url)
    without = cert_render.html_to_pdf(html, variant=None)
    assert "PLOT-TEXT-42" not in " ".join(cert_pdf.pdf_page_texts(without))


def test_round_to_U_two_significant_digits_and_matching_value():
    v, u = formatting.round_to_U(1.3213640693571493, 2.1e-5)
    assert (v, u) == ("1.321364", "0.000021")
    v, u = formatting.round_to_U(528.926756, 12.34)
    assert (v, u) == ("529", "12")
    assert formatting.round_to_U(0.5, None) == ("0.5", "–")
    assert formatting.round_to_U(None, 1.0) == ("–", "–")


def test_bundled_fonts_only(issued):
    """The PDF uses only the fonts shipped in templates/fonts (no machine-dependent font)."""
    import io

    from pypdf import PdfReader
    names, seen = set(), set()

    def walk(resources):          # page resources and those of form XObjects (the plots)
        resources = resources.get_object()
        for f in resources.get("/Font", {}).values():
            names.add(str(f.get_object()["/BaseFont"]).split("+")[-1])
        for x in resources.get("/XObject", {}).values():
            x = x.get_object()
            if "/Resources" in x and id(x) not in seen:
                seen.add(id(x))
                walk(x["/Resources"])

    for page in PdfReader(io.BytesIO(issued["pdf"])).pages:
        walk(page["/Resources"])
    assert names and names <= {"CertSans", "CertSans-Bold", "CertSans-Oblique", "CertMono",
                               "CertMono-Bold"}, names


def test_text_table_aligns_columns_escapes_and_keeps_notes():
    """The certificate's numeric tables are preformatted text (docs/performance.md): every
    row's cells start (left-aligned) or end (right-aligned) in the same character column,
    cell text is escaped, coloured cells keep their class, notes sit under their row."""
    import html as _html

    rows = [["scale factor", "K1", "1.318380", "0.000089", "mA/g"],
            "not evaluated: <b>no</b> data",
            ["bias", "k0", ("-0.00331", "verdict-fail"), "[0.8e-5 … 4.0e-5]", "g"],
            ["cross-coupling on a_i*a_P", "MiP", "4.1e-5", "3.2e-5", "mA/g²"]]
    out = str(cert_render.text_table([["quantity", "symbol", "value", "U (k = 2)", "unit"]],
                                     rows, "llrrl"))
    assert "&lt;b&gt;no&lt;/b&gt;" in out
    assert '<span class="verdict-fail">-0.00331</span>' in out
    plain = [_html.unescape(re.sub(r"<[^>]+>", "", ln)) for ln in out.split("\n")]
    table = [ln for i, ln in enumerate(plain) if i != 2]           # header + 3 rows
    note = plain[2]
    cells = [[r[0], r[1], r[2] if isinstance(r[2], str) else r[2][0], r[3], r[4]]
             for r in [["quantity", "symbol", "value", "U (k = 2)", "unit"]]
             + [r for r in rows if not isinstance(r, str)]]
    starts = [[ln.index(c, 0 if j == 0 else ln.index(cells[i][j - 1]) + len(cells[i][j - 1]))
               for j, c in enumerate(cells[i])] for i, ln in enumerate(table)]
    ends = [[s + len(c) for s, c in zip(st, cs)] for st, cs in zip(starts, cells)]
    for col, how in enumerate("llrrl"):
        edge = {st[col] for st in starts} if how == "l" else {e[col] for e in ends}
        assert len(edge) == 1, (col, edge, table)
    assert note.strip() == "not evaluated: <b>no</b> data"
    assert note.index("not") == starts[0][1]            # indented to the second column
    assert all(not ln.endswith(" ") for ln in plain)
