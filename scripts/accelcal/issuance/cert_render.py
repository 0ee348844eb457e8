"""Certificate and lot-summary rendering (Jinja2 -> HTML -> WeasyPrint PDF/A-3b).

* Jinja2 autoescaping is on for every template: text from the archive
  (serials, operator, customer) is inert.
* WeasyPrint fetches only files inside ``templates/`` (the stylesheet and the
  bundled fonts) and the plots generated for the document being rendered
  (``templates/generated/<name>``, served from memory, never from disk);
  every other URL (http, https, data, file outside templates, anything from
  the archive) is refused.
* Plots are ``<img>`` of in-memory SVG rather than inline ``<svg>``: the
  HTML parser and the CSS cascade then skip their nodes (~10 % of a render).
  Their lettering is HTML text over the images, not SVG text, which WeasyPrint
  lays out letter by letter (``plots.lettering_html``, docs/certificates.md).
* One process keeps one parsed stylesheet and one FontConfiguration.
* Output is byte-reproducible: fonts are bundled (``templates/fonts``), the
  PDF dates are the issue date, ``SOURCE_DATE_EPOCH`` is pinned to the issue
  date while WeasyPrint/fontTools write the font subsets, attachments carry
  the issue date, and the PDF /ID is WeasyPrint's hash of the content.
* The PDF is PDF/A-3b; ``results.json`` is embedded as an associated file
  with ``/AFRelationship /Data`` (ISO 19005-3), so the certificate carries its
  machine-readable results.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import io
import os
from pathlib import Path

from .formatting import fmt_sig

TEMPLATES = Path(__file__).resolve().parents[3] / "templates"
PDF_VARIANT = "pdf/a-3b"
PDF_LANG = "en"

_ENV = None
_CSS = None
_FONTS = None
_FETCHER = None
_ASSETS = {}       # name -> bytes: generated images of the render in progress
GENERATED = "generated"


class FetchRefused(ValueError):
    """A URL outside ``templates/`` was requested while rendering."""


def _check_url(url):
    """Path of a ``file:`` URL inside ``templates/``; :class:`FetchRefused` otherwise."""
    from urllib.parse import unquote, urlparse

    u = urlparse(url)
    if u.scheme != "file":
        raise FetchRefused(f"refused to fetch {url!r}: only template assets may be loaded")
    path = Path(unquote(u.path)).resolve()
    if TEMPLATES.resolve() not in path.parents:
        raise FetchRefused(f"refused to fetch {url!r}: outside the templates folder")
    return path


def _fetcher():
    """The WeasyPrint URL fetcher restricted to ``templates/`` (created once)."""
    global _FETCHER
    if _FETCHER is None:
        from weasyprint.urls import URLFetcher, URLFetcherResponse

        class SafeURLFetcher(URLFetcher):
            def fetch(self, url, headers=None):
                path = _check_url(url)
                if path.parent == TEMPLATES.resolve() / GENERATED:
                    if path.name not in _ASSETS:
                        raise FetchRefused(f"refused to fetch {url!r}: no such generated asset")
                    return URLFetcherResponse(path.as_uri(), _ASSETS[path.name], status=200,
                                              headers={"Content-Type": "image/svg+xml"})
                return URLFetcherResponse(path.as_uri(), path.read_bytes(), status=200)

        _FETCHER = SafeURLFetcher(allowed_protocols=("file",))
    return _FETCHER


def safe_url_fetcher(url, *args, **kwargs):
    """Fetch ``url`` only if it is a file under ``templates/`` (no network, no archive).

    Raises
    ------
    FetchRefused
        For any other URL.
    """
    return _fetcher().fetch(url)


def env():
    """The Jinja2 environment (autoescape on, strict undefined)."""
    global _ENV
    if _ENV is None:
        import jinja2

        _ENV = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                                  autoescape=True, undefined=jinja2.StrictUndefined,
                                  trim_blocks=True, lstrip_blocks=True)
        _ENV.filters["sig"] = fmt_sig
        _ENV.globals["text_table"] = text_table
    return _ENV


def text_table(header, rows, align):
    """Body of a ``<pre>`` table: columns padded to their widest cell, two spaces apart.

    WeasyPrint lays out every table cell as its own block (≈ 0.6 ms a cell, half the
    render of the certificate's tables); a preformatted block of monospace lines costs a
    small part of that.  The certificate's numeric tables are therefore set as text.

    Parameters
    ----------
    header : list of list of str
        Header lines (one list of column titles per line), set in ``<b class="th">``.
    rows : list
        A row is a list of cells (str, or ``(str, css_class)`` for a coloured cell), or a
        str: a note line under the previous row (``<span class="why">``, indented).
    align : str
        One letter per column: ``l`` left, ``r`` right.

    Returns
    -------
    markupsafe.Markup
        Escaped lines joined by newlines, for ``<pre class="tt">``.
    """
    from markupsafe import Markup, escape

    def text(c):
        return c[0] if isinstance(c, tuple) else str(c)

    cells = [r for r in header] + [r for r in rows if not isinstance(r, str)]
    widths = [max(len(text(r[i])) for r in cells) for i in range(len(align))]

    def line(r):
        out = []
        for i, (c, a, w) in enumerate(zip(r, align, widths)):
            t = text(c)
            pad = " " * (w - len(t))
            if i == len(align) - 1 and a == "l":
                pad = ""                  # no trailing blanks
            t = escape(t)
            if isinstance(c, tuple):
                t = Markup('<span class="{}">{}</span>').format(c[1], t)
            out.append(Markup(pad) + t if a == "r" else t + Markup(pad))
        return Markup("  ").join(out)

    lines = [Markup('<b class="th">{}</b>').format(Markup("\n").join(line(h) for h in header))]
    for r in rows:
        if isinstance(r, str):
            lines.append(Markup('<span class="why">{}</span>').format(
                " " * (widths[0] + 2) + r))
        else:
            lines.append(line(r))
    return Markup("\n").join(lines)


#: templates of the HTML pages, not of the certificate: a change of them issues no revision
NOT_CERTIFICATE = ("lot-summary.html.j2", "trends.html.j2")


def templates_sha256():
    """sha256 over the certificate's files of ``templates/`` (relative name and bytes, sorted).

    Recorded in the provenance: a change of template, stylesheet or font
    changes the certificate's content hash and therefore issues a new revision.
    """
    h = hashlib.sha256()
    for p in sorted(TEMPLATES.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts and p.name not in NOT_CERTIFICATE:
            rel = p.relative_to(TEMPLATES).as_posix().encode()
            data = p.read_bytes()
            h.update(len(rel).to_bytes(4, "big") + rel + len(data).to_bytes(8, "big") + data)
    return h.hexdigest()


def _release():
    """Drop the cached FontConfiguration before interpreter shutdown (clean __del__)."""
    global _CSS, _FONTS
    _CSS = _FONTS = None


def _weasy():
    global _CSS, _FONTS
    import weasyprint
    from weasyprint.text.fonts import FontConfiguration

    if _FONTS is None:
        import atexit

        atexit.register(_release)
        _FONTS = FontConfiguration()
        _CSS = weasyprint.CSS(filename=str(TEMPLATES / "certificate.css"), font_config=_FONTS,
                              url_fetcher=_fetcher())
    return weasyprint, _CSS, _FONTS


def date_epoch(date):
    """Seconds since 1970-01-01T00:00:00Z of an ISO date ``YYYY-MM-DD`` (UTC midnight)."""
    d = _dt.date.fromisoformat(str(date)[:10])
    return int(_dt.datetime(d.year, d.month, d.day, tzinfo=_dt.timezone.utc).timestamp())


@contextlib.contextmanager
def _source_date_epoch(epoch):
    """Pin ``SOURCE_DATE_EPOCH`` (fontTools' head.modified of the font subsets)."""
    old = os.environ.get("SOURCE_DATE_EPOCH")
    os.environ["SOURCE_DATE_EPOCH"] = str(int(epoch))
    try:
        yield
    finally:
        if old is None:
            del os.environ["SOURCE_DATE_EPOCH"]
        else:
            os.environ["SOURCE_DATE_EPOCH"] = old


def svg_asset(svg):
    """(name, bytes) of a generated SVG image; its ``src`` is ``generated/<name>``.

    The name is the sha256 of the bytes, so equal plots share a name and a
    name always means the same content.
    """
    data = svg.encode("utf-8")
    return f"plot-{hashlib.sha256(data).hexdigest()[:32]}.svg", data


def html_to_pdf(html, attachments=None, date=None, variant=PDF_VARIANT, assets=None):
    """Render HTML to PDF bytes with the project's stylesheet, fonts and safe fetcher.

    Parameters
    ----------
    html : str
        The document (its ``<meta name="dcterms.created">`` sets the PDF dates).
    attachments : list of dict, optional
        Each ``{"name": str, "data": bytes, "description": str,
        "relationship": "Data" | "Source" | ...}``; embedded as associated files.
    date : str, optional
        ISO date used for every timestamp written (font subsets, attachments);
        default 1970-01-01.  Never the wall clock.
    variant : str or None
        WeasyPrint ``pdf_variant`` (default PDF/A-3b).
    assets : dict, optional
        ``{name: bytes}`` of generated SVG images (:func:`svg_asset`), served
        to this render only as ``generated/<name>``.

    Returns
    -------
    bytes
        The PDF; identical bytes for identical arguments.
    """
    weasyprint, css, fonts = _weasy()
    epoch = date_epoch(date) if date else 0
    when = _dt.datetime.fromtimestamp(epoch, tz=_dt.timezone.utc)
    att = [weasyprint.Attachment(file_obj=io.BytesIO(a["data"]), name=a["name"],
                                 description=a.get("description"), created=when,
                                 modified=when, relationship=a.get("relationship", "Data"),
                                 url_fetcher=_fetcher())
           for a in attachments or []]
    _ASSETS.clear()
    _ASSETS.update(assets or {})
    try:
        with _source_date_epoch(epoch):
            doc = weasyprint.HTML(string=html, base_url=TEMPLATES.as_uri() + "/",
                                  url_fetcher=_fetcher())
            return doc.write_pdf(stylesheets=[css], font_config=fonts, attachments=att,
                                 pdf_variant=variant, uncompressed_pdf=False,
                                 finisher=_finish)
    finally:
        _ASSETS.clear()


def _finish(document, pdf):
    """WeasyPrint's ``finisher`` (its public post-processing hook, before the file is written).

    * ``/Lang``: the document language is set here, not by ``<html lang>``: a ``lang``
      on the elements makes WeasyPrint ask pyphen for a hyphenation dictionary at each
      line it wraps (``hyphens: manual`` or not), ≈ 3,000 calls a certificate.
    * ``/AF``: WeasyPrint 70 lists each attachment twice in the catalog: keep one of each.
    * Streams deflated once, here (:func:`_deflate_streams`).
    """
    import pydyf

    pdf.catalog["Lang"] = pydyf.String(PDF_LANG)
    af = pdf.catalog.get("AF")
    if af is not None:
        seen, keep = set(), pydyf.Array()
        for ref in af:
            if ref not in seen:
                seen.add(ref)
                keep.append(ref)
        pdf.catalog["AF"] = keep
    _deflate_streams(pdf)


#: zlib level of the PDF's streams.  pydyf deflates at level 9, and twice (once to hash the
#: document for its /ID, once to write it): 80 ms of a certificate's pages, fonts and
#: attachment.  Level 5 takes 6 ms for 3 % more bytes (docs/performance.md).
DEFLATE_LEVEL = 5
_DEFLATED = {}       # sha256 of raw bytes -> deflated bytes, of the previous document's streams


def _deflate_streams(pdf):
    """Deflate every stream pydyf would compress, once; reuse what the last PDF had.

    A stream to compress (``compress`` true, content all ``bytes``) becomes the same
    stream already deflated: ``/Filter /FlateDecode`` in its dictionary, ``compress``
    off, so pydyf writes the bytes as they are.  The dictionary keeps pydyf's key order
    (``Filter`` then ``Length``).  Equal raw bytes give equal deflated bytes, so the
    streams that repeat from one certificate to the next (font subsets, the sRGB
    profile) are deflated once per process; only the previous document's streams are
    kept.  A stream of another shape is left to pydyf.
    """
    import zlib

    kept = {}
    for obj in pdf.objects:
        items = getattr(obj, "stream", None)
        if not getattr(obj, "compress", False) or not isinstance(items, list) \
                or not all(isinstance(i, bytes) for i in items) \
                or not isinstance(getattr(obj, "extra", None), dict):
            continue
        raw = b"\n".join(items)
        key = hashlib.sha256(raw).digest()
        data = kept.get(key) or _DEFLATED.get(key) or zlib.compress(raw, DEFLATE_LEVEL)
        kept[key] = data
        obj.extra["Filter"] = "/FlateDecode"
        obj.stream = [data]
        obj.compress = False
    _DEFLATED.clear()
    _DEFLATED.update(kept)


def render_certificate(context):
    """HTML of one certificate from its context dict."""
    return env().get_template("certificate.html.j2").render(**context)


def render_summary(context):
    """HTML of one lot summary from its context dict."""
    return env().get_template("lot-summary.html.j2").render(**context)
