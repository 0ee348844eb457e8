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
  machine-readable results; the Digital Calibration Certificate
  ``certificate.dcc.xml`` (:mod:`accelcal.dcc`) with ``/AFRelationship
  /Alternative`` (the same statement in another form), before signing: the PAdES
  signature covers both.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import io
import os
from pathlib import Path

from .formatting import fmt_sig

TEMPLATES = Path(__file__).resolve().parents[2] / "templates"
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


def dcc_attachment(dcc_bytes, certificate_id):
    """The attachment (:func:`html_to_pdf`) of the DCC: ``certificate.dcc.xml``, an
    associated file with relationship "Alternative" (ISO 19005-3: an alternative
    representation of the document's content).

    Parameters
    ----------
    dcc_bytes : bytes
        :func:`accelcal.dcc.build` output.
    certificate_id : str
    """
    from .dcc import DSI_VERSION, FILE_NAME, SCHEMA_VERSION

    return {"name": FILE_NAME, "data": dcc_bytes, "relationship": "Alternative",
            "description": f"Digital Calibration Certificate {certificate_id} (PTB DCC "
                           f"{SCHEMA_VERSION}, D-SI {DSI_VERSION})"}


def render_certificate(context):
    """HTML of one certificate from its context dict."""
    return env().get_template("certificate.html.j2").render(**context)


def render_summary(context):
    """HTML of one lot summary from its context dict."""
    return env().get_template("lot-summary.html.j2").render(**context)


# --- reading a certificate back (verification, tests) -------------------------------------

def pdf_attachments(pdf):
    """Embedded files of a PDF: ``{name: (bytes, AFRelationship or None)}``.

    Parameters
    ----------
    pdf : bytes or path
    """
    from pypdf import PdfReader

    data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
    reader = PdfReader(io.BytesIO(data))
    out = {}
    root = reader.trailer["/Root"]
    names = root.get("/Names", {}).get_object() if "/Names" in root else {}
    ef = names.get("/EmbeddedFiles") if names else None
    if ef is None:
        return out
    arr = ef.get_object().get("/Names", [])
    for i in range(0, len(arr), 2):
        spec = arr[i + 1].get_object()
        name = str(spec.get("/UF", spec.get("/F", arr[i])))
        stream = spec["/EF"]["/F"].get_object()
        rel = spec.get("/AFRelationship")
        out[name] = (stream.get_data(), None if rel is None else str(rel).lstrip("/"))
    return out


def pdf_catalog_af(pdf):
    """Names of the files listed in the catalog's /AF array (associated files)."""
    from pypdf import PdfReader

    data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
    root = PdfReader(io.BytesIO(data)).trailer["/Root"]
    return [str(f.get_object().get("/UF", f.get_object().get("/F")))
            for f in root.get("/AF", [])]


def pdf_xmp(pdf):
    """The XMP metadata packet of a PDF as text ('' when absent)."""
    from pypdf import PdfReader

    data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
    root = PdfReader(io.BytesIO(data)).trailer["/Root"]
    if "/Metadata" not in root:
        return ""
    return root["/Metadata"].get_object().get_data().decode("utf-8", "replace")


def pdfa_identification(pdf):
    """(part, conformance) declared in the XMP ``pdfaid`` schema, e.g. ``("3", "B")``."""
    import re

    x = pdf_xmp(pdf)
    part = re.search(r'pdfaid:part(?:="|>)\s*(\d)', x)
    conf = re.search(r'pdfaid:conformance(?:="|>)\s*([ABU])', x)
    return (part.group(1) if part else None, conf.group(1) if conf else None)


def pdf_page_texts(pdf):
    """Extracted text of every page (pypdf), for checks of headers and footers."""
    from pypdf import PdfReader

    data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
    return [p.extract_text() or "" for p in PdfReader(io.BytesIO(data)).pages]


# --- PAdES signature (pyHanko) --------------------------------------------------------------
#
# config ``signing: {pkcs12: PATH, passphrase_env: ENV_VAR_NAME, timestamp_url: URL}``;
# the passphrase is read from the environment variable named there, never from the
# configuration, and never printed.  Without ``signing.pkcs12`` every certificate is an
# unsigned draft (signature box and results.json ``signature``).  docs/certificates.md.

UNSIGNED = "unsigned draft"
SIGNED = "signed"
SIGNATURE_FIELD = "Signature1"

_SIGNER = {}          # (path, env name, mtime) -> (SimpleSigner, identity dict)


class SigningError(RuntimeError):
    """The signing key is configured but cannot be used (missing file or passphrase)."""


def signing_config(cfg):
    """The ``signing`` block when a key is configured, else None."""
    s = (cfg or {}).get("signing") or {}
    return s if s.get("pkcs12") else None


def _signer(scfg):
    """(SimpleSigner, identity) of the configured PKCS#12 key, loaded once per process."""
    from pyhanko.sign import signers

    path = Path(scfg["pkcs12"]).expanduser()
    env_name = scfg.get("passphrase_env")
    try:
        key = (str(path.resolve()), env_name, path.stat().st_mtime_ns)
    except OSError as e:
        raise SigningError(f"signing key {path}: {e.strerror}") from None
    if key not in _SIGNER:
        passphrase = None
        if env_name:
            if env_name not in os.environ:
                raise SigningError(f"signing key {path}: the passphrase variable "
                                   f"{env_name} is not set in the environment")
            passphrase = os.environ[env_name].encode()
        try:
            signer = signers.SimpleSigner.load_pkcs12_data(path.read_bytes(), [],
                                                           passphrase=passphrase)
        except ValueError:
            # the passphrase itself is never part of a message
            raise SigningError(f"signing key {path}: cannot be opened (wrong passphrase "
                               f"in {env_name or '(no passphrase_env)'}, or not PKCS#12)"
                               ) from None
        algo = signer.signing_cert.public_key.algorithm
        if algo not in ("rsa", "rsassa_pss"):
            # pyHanko declares ECDSA (P-256/384/521) and EdDSA signatures with the
            # ISO 32002 extension, which raises the file to PDF 2.0: no longer PDF/A-3
            raise SigningError(f"signing key {path}: {algo.upper()} key; PDF/A-3b "
                               "certificates need an RSA key (pyHanko marks ECDSA/EdDSA "
                               "signatures as PDF 2.0)")
        _SIGNER[key] = (signer, certificate_identity(signer.signing_cert.dump()))
    return _SIGNER[key]


def certificate_identity(der):
    """Subject, issuer, serial, validity and sha256 of a DER X.509 certificate."""
    from cryptography import x509

    c = x509.load_der_x509_certificate(der)
    return {"subject": c.subject.rfc4514_string(), "issuer": c.issuer.rfc4514_string(),
            "serial_number": format(c.serial_number, "X"),
            "not_after_utc": c.not_valid_after_utc.strftime("%Y-%m-%dT%H:%M:%SZ"),
            "certificate_sha256": hashlib.sha256(der).hexdigest()}


def signature_level(scfg):
    """PAdES baseline level: B-T with a timestamp server, else B-B."""
    return "PAdES B-T" if scfg.get("timestamp_url") else "PAdES B-B"


def signature_record(cfg):
    """The results.json ``signature`` object (known before the PDF is signed).

    ``{"status": "signed", "level": "PAdES B-B" | "PAdES B-T", "signer": subject,
    "issuer", "serial_number", "not_after_utc", "certificate_sha256"}`` when a key is
    configured, else ``{"status": "unsigned draft", "reason": ...}``.  It holds no
    signing time, so an unchanged rerun keeps the content hash (and the revision).

    Raises
    ------
    SigningError
        A key is configured but cannot be loaded: a fault of the installation, the
        job fails (never a silent unsigned certificate).
    """
    scfg = signing_config(cfg)
    if scfg is None:
        return {"status": UNSIGNED,
                "reason": "no signing key configured (config signing.pkcs12); not valid "
                          "as an issued certificate until signed"}
    ident = _signer(scfg)[1]
    return {"status": SIGNED, "level": signature_level(scfg), "signer": ident["subject"],
            **{k: ident[k] for k in ("issuer", "serial_number", "not_after_utc",
                                     "certificate_sha256")}}


def _timestamper(scfg):
    if not scfg.get("timestamp_url"):
        return None
    from pyhanko.sign.timestamps import HTTPTimeStamper

    return HTTPTimeStamper(scfg["timestamp_url"], timeout=scfg.get("timestamp_timeout_s", 10))


def sign_pdf(pdf, cfg, reason=None, timestamper=None, attempts=3):
    """PAdES-sign PDF bytes with the configured key (incremental update, PDF/A kept).

    pyHanko rewrites the XMP packet with ``pdf:Producer`` = its own name
    (``pyHanko <version>``) and appends that name to the Info ``/Producer``;
    PDF/A requires both equal.  Before signing, in the same incremental update,
    the Info ``/Producer`` is set to exactly that name, so both say the program
    that wrote the signed revision (the unsigned revision inside keeps
    WeasyPrint's).  Both modification dates are pyHanko's clock: on the rare
    second boundary between its two reads the result is signed again.

    Parameters
    ----------
    pdf : bytes
        The rendered PDF/A-3b certificate.
    cfg : dict
        Configuration with a ``signing`` block (:func:`signing_config`).
    timestamper : pyhanko TimeStamper, optional
        Overrides ``signing.timestamp_url`` (tests use a local one).

    Returns
    -------
    bytes
    """
    from pyhanko.pdf_utils import generic
    from pyhanko.pdf_utils.incremental_writer import IncrementalPdfFileWriter
    from pyhanko.pdf_utils.metadata.model import VENDOR
    from pyhanko.sign import fields, signers

    scfg = signing_config(cfg)
    signer, ident = _signer(scfg)
    ts = timestamper if timestamper is not None else _timestamper(scfg)
    meta = signers.PdfSignatureMetadata(
        field_name=SIGNATURE_FIELD, subfilter=fields.SigSeedSubFilter.PADES,
        md_algorithm="sha256", reason=reason, name=ident["subject"],
        location=(cfg.get("laboratory") or {}).get("name"))
    for _ in range(attempts):
        w = IncrementalPdfFileWriter(io.BytesIO(pdf), strict=False)
        info_ref = w.trailer.raw_get("/Info")
        info_ref.get_object()["/Producer"] = generic.TextStringObject(VENDOR)
        w.mark_update(info_ref)
        out = signers.sign_pdf(w, meta, signer=signer, timestamper=ts).getvalue()
        if pdf_version(out) != pdf_version(pdf):
            raise SigningError(f"signing changed the PDF version to {pdf_version(out)}: "
                               "no longer PDF/A-3b")
        if _dates_agree(out):
            return out
    raise SigningError("the Info and XMP modification dates of the signed PDF differ")


def pdf_version(pdf):
    """PDF version in force: the catalog's /Version if present, else the header's."""
    from pypdf import PdfReader

    r = PdfReader(io.BytesIO(pdf))
    v = r.trailer["/Root"].get("/Version")
    return str(v).lstrip("/") if v is not None else r.pdf_header.replace("%PDF-", "")


def _dates_agree(pdf):
    """Info /ModDate and XMP xmp:ModifyDate name the same instant (PDF/A)."""
    import re

    from pypdf import PdfReader

    info = PdfReader(io.BytesIO(pdf)).metadata or {}
    m = re.search(r"xmp:ModifyDate(?:=\"|>)([^\"<]+)", pdf_xmp(pdf))
    if "/ModDate" not in info or m is None:
        return False
    d = _pdf_date(str(info["/ModDate"]))
    return d is not None and d == _dt.datetime.fromisoformat(m.group(1))


def _pdf_date(s):
    """datetime of a PDF date string ``D:YYYYMMDDHHmmSS[Z|+HH'mm']``."""
    import re

    m = re.match(r"D:(\d{14})(Z|[+-]\d\d'?\d\d'?)?", s)
    if not m:
        return None
    tz = (m.group(2) or "Z").replace("'", "")
    tz = "+0000" if tz == "Z" else tz
    return _dt.datetime.strptime(m.group(1) + tz, "%Y%m%d%H%M%S%z")


def pdf_info(pdf):
    """The Info dictionary of the last revision as ``{key: str}``."""
    from pypdf import PdfReader

    data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
    return {k: str(v) for k, v in (PdfReader(io.BytesIO(data)).metadata or {}).items()}


def validate_signatures(pdf, trust_der=None):
    """Validate every signature of a PDF with pyHanko's validator.

    Parameters
    ----------
    pdf : bytes or path
    trust_der : list of bytes, optional
        DER certificates to trust as roots.  Default: each signature's own signer
        certificate (integrity and the signer's key are checked; *who* the signer
        is must then be checked by the caller, e.g. against the certificate
        sha256 recorded in results.json).

    Returns
    -------
    list of dict
        One per signature: ``field``, ``intact``, ``valid``, ``trusted``,
        ``coverage`` (pyHanko's ``SignatureCoverageLevel`` name), ``signer``
        (:func:`certificate_identity`), ``timestamp`` (bool: a signature
        timestamp token is present and valid), ``signing_time`` (ISO or None),
        ``ok`` (intact, valid, trusted and covering the entire file).
    """
    from asn1crypto import x509 as ax509
    from pyhanko.pdf_utils.reader import PdfFileReader
    from pyhanko.sign.validation import validate_pdf_signature
    from pyhanko.sign.validation.settings import KeyUsageConstraints
    from pyhanko_certvalidator import ValidationContext

    data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
    reader = PdfFileReader(io.BytesIO(data), strict=False)
    out = []
    for sig in reader.embedded_signatures:
        cert = sig.signer_cert
        roots = ([ax509.Certificate.load(d) for d in trust_der] if trust_der
                 else [cert])
        vc = ValidationContext(trust_roots=roots, allow_fetching=False)
        st = validate_pdf_signature(sig, vc, key_usage_settings=KeyUsageConstraints(
            key_usage={"non_repudiation"}))
        ts = st.timestamp_validity
        cov = st.coverage.name if st.coverage is not None else None
        out.append({"field": sig.field_name, "intact": bool(st.intact),
                    "valid": bool(st.valid), "trusted": bool(st.trusted), "coverage": cov,
                    "signer": certificate_identity(cert.dump()),
                    "timestamp": bool(ts is not None and ts.intact and ts.valid),
                    "signing_time": st.signer_reported_dt.isoformat()
                    if st.signer_reported_dt else None,
                    "ok": bool(st.intact and st.valid and st.trusted
                               and cov == "ENTIRE_FILE")})
    return out
