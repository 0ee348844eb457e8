"""Process-wide memos for WeasyPrint (pure speed-ups, byte-identical output).

1. Font subsetting.

Without HarfBuzz-subset (libharfbuzz-subset0; now a system requirement, see README) WeasyPrint
subsets every embedded font with fontTools for every PDF: about 0.1-0.2 s per
font and document, i.e. a third of a certificate's render time.  Certificates
of one template use the same fonts and, almost always, the same set of glyphs,
so the subset font bytes are the same from one serial to the next.

:func:`install` wraps ``weasyprint.pdf.fonts.Font.subset`` so that the subset
is computed once per (font bytes, face index, glyph set, hinting, notdef flag,
``SOURCE_DATE_EPOCH``) and reused.  The result is byte-identical to an
uncached render (the key holds everything the subsetter reads), only faster.
The memo is bounded (least recently used entries are dropped).

2. ``pyphen.language_fallback``: WeasyPrint calls it for every line it tries
   to break in an element with a ``lang`` (the certificate's ``<html
   lang="en">``), and each call rebuilds a dict of every hyphenation language.
   It is a pure function of its argument: memoised with ``functools.lru_cache``.

3. ``pydyf.PDF.write`` serialises (and deflates, level 9) every stream twice:
   once to hash the document for the ``/ID`` and once to write it.  Nothing
   changes a stream in between, so during one ``write`` call the bytes of
   each stream are computed once and reused (about 5 % of a certificate).

:func:`install` applies all three, once per process (idempotent).
"""
from __future__ import annotations

import functools
import hashlib
import os
from collections import OrderedDict

MAX_ENTRIES = 64

_MEMO: OrderedDict = OrderedDict()
_STATS = {"hits": 0, "misses": 0}
_INSTALLED = False


def _key(font, to_unicode, hinting):
    h = hashlib.sha256(font.file_content).hexdigest()
    gids = tuple(sorted(to_unicode))
    return (h, font.index, gids, bool(hinting), bool(font.missing),
            os.environ.get("SOURCE_DATE_EPOCH"))


def install():
    """Install the memos (idempotent); returns True when installed."""
    global _INSTALLED
    if _INSTALLED:
        return True
    try:
        from weasyprint.pdf import fonts as wfonts
        from weasyprint.text import line_break
    except ImportError:  # pragma: no cover - weasyprint is pinned
        return False
    pyphen = getattr(line_break, "pyphen", None)
    if pyphen is not None and not hasattr(pyphen.language_fallback, "cache_info"):
        pyphen.language_fallback = functools.lru_cache(maxsize=256)(pyphen.language_fallback)
    original = getattr(wfonts.Font, "subset", None)
    if original is None:  # pragma: no cover - another WeasyPrint: leave it alone
        return False

    def subset(self, to_unicode, hinting):
        if not to_unicode:
            return original(self, to_unicode, hinting)
        key = _key(self, to_unicode, hinting)
        hit = _MEMO.get(key)
        if hit is not None:
            _MEMO.move_to_end(key)
            _STATS["hits"] += 1
            self.file_content = hit
            return None
        _STATS["misses"] += 1
        out = original(self, to_unicode, hinting)
        _MEMO[key] = self.file_content
        while len(_MEMO) > MAX_ENTRIES:
            _MEMO.popitem(last=False)
        return out

    subset.__wrapped__ = original
    wfonts.Font.subset = subset
    _install_stream_memo()
    _INSTALLED = True
    return True


def _install_stream_memo():
    import pydyf

    stream_data = pydyf.Stream.data
    original_write = pydyf.PDF.write

    def write(self, *args, **kwargs):
        memo = {}

        def data(obj):
            hit = memo.get(id(obj))
            if hit is not None and hit[0] is obj:
                return hit[1]
            value = stream_data.fget(obj)
            memo[id(obj)] = (obj, value)   # obj kept alive: its id cannot be reused
            return value

        pydyf.Stream.data = property(data)
        try:
            return original_write(self, *args, **kwargs)
        finally:
            pydyf.Stream.data = stream_data

    write.__wrapped__ = original_write
    pydyf.PDF.write = write


def uninstall():
    """Restore WeasyPrint's own functions and clear the memo (tests)."""
    global _INSTALLED
    if not _INSTALLED:
        return
    import pydyf
    from weasyprint.pdf import fonts as wfonts
    from weasyprint.text import line_break

    wfonts.Font.subset = wfonts.Font.subset.__wrapped__
    pydyf.PDF.write = pydyf.PDF.write.__wrapped__
    fb = line_break.pyphen.language_fallback
    if hasattr(fb, "__wrapped__"):
        line_break.pyphen.language_fallback = fb.__wrapped__
    _MEMO.clear()
    _INSTALLED = False


def stats():
    """Counts of memo hits and misses in this process."""
    return dict(_STATS)
