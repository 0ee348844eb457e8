"""Certificate and lot-summary rendering (Jinja2 -> HTML -> WeasyPrint PDF).

* Jinja2 autoescaping is on for every template: text from the archive
  (serials, operator, customer) is inert.
* WeasyPrint fetches only files inside ``templates/``; every other URL
  (http, https, file outside templates, data from the archive) is refused.
* One process keeps one parsed stylesheet and one FontConfiguration.
"""
from __future__ import annotations

import os
from pathlib import Path

TEMPLATES = Path(__file__).resolve().parents[2] / "templates"

_ENV = None
_CSS = None
_FONTS = None


class FetchRefused(ValueError):
    pass


def safe_url_fetcher(url, *args, **kwargs):
    """URL fetcher allowing only files under ``templates/`` (no network, no archive)."""
    from urllib.parse import unquote, urlparse

    import weasyprint

    u = urlparse(url)
    if u.scheme != "file":
        raise FetchRefused(f"refused to fetch {url!r}: only template assets may be loaded")
    path = Path(unquote(u.path)).resolve()
    if TEMPLATES.resolve() not in path.parents:
        raise FetchRefused(f"refused to fetch {url!r}: outside the templates folder")
    return weasyprint.default_url_fetcher(url, *args, **kwargs)


def env():
    """The Jinja2 environment (autoescape on, strict undefined)."""
    global _ENV
    if _ENV is None:
        import jinja2

        _ENV = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                                  autoescape=True, undefined=jinja2.StrictUndefined,
                                  trim_blocks=True, lstrip_blocks=True)
        _ENV.filters["sig"] = fmt_sig
    return _ENV


def fmt_sig(v, digits=6):
    """Format a number with ``digits`` significant digits ('-' for None)."""
    if v is None:
        return "–"
    return f"{v:.{digits}g}"


def _weasy():
    global _CSS, _FONTS
    import weasyprint
    from weasyprint.text.fonts import FontConfiguration

    if _FONTS is None:
        _FONTS = FontConfiguration()
        _CSS = weasyprint.CSS(filename=str(TEMPLATES / "certificate.css"), font_config=_FONTS,
                              url_fetcher=safe_url_fetcher)
    return weasyprint, _CSS, _FONTS


def html_to_pdf(html, attachments=None, metadata=None):
    """Render HTML to PDF bytes with the project's stylesheet and safe fetcher."""
    weasyprint, css, fonts = _weasy()
    os.environ.setdefault("SOURCE_DATE_EPOCH", "0")
    doc = weasyprint.HTML(string=html, base_url=str(TEMPLATES) + "/",
                          url_fetcher=safe_url_fetcher)
    return doc.write_pdf(stylesheets=[css], font_config=fonts, attachments=attachments or [],
                         uncompressed_pdf=False)


def render_certificate(context):
    """HTML of one certificate from its context dict."""
    return env().get_template("certificate.html.j2").render(**context)


def render_summary(context):
    return env().get_template("lot-summary.html.j2").render(**context)
