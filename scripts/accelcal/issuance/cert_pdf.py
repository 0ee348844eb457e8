"""Reading a certificate PDF back: attachments, PDF/A identification, XMP, texts, dates.

Used by the batch job (a certificate on disk carries its results.json) and by the tests
and tools that check what was issued; nothing here writes.
"""
from __future__ import annotations

import datetime as _dt
import io
from pathlib import Path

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
