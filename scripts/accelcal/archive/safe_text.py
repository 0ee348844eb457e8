"""Text from the archive made safe to show: control and invisible characters escaped.

Every reason that quotes the archive (a serial name, a header, a lot.yaml value)
quotes it through :func:`show`, so a rejection never carries a terminal escape, a
bidirectional override or a line break of the archive's into a log or a report.
"""
from __future__ import annotations

import unicodedata

#: Longest text field of lot.yaml (operator, customer, equipment model ...), characters.
MAX_TEXT_CHARS = 200


# --- text from the archive, safe to show ------------------------------------------------------

#: Unicode categories never let through unescaped: controls, format characters (bidi
#: overrides such as U+202E, zero-width ...), lone surrogates, private use, unassigned,
#: line/paragraph separators.
_UNSAFE_CATEGORIES = frozenset(("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"))


def unsafe_char(c):
    """True for a character that must not reach a certificate, a summary or a log as is."""
    return unicodedata.category(c) in _UNSAFE_CATEGORIES


def _esc(c):
    o = ord(c)
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}" if o < 0x10000 else f"\\U{o:08x}"


def show(text, limit=120):
    """``text`` safe to print: unsafe characters escaped (``\x07``, ``\u202e``, ``\udcff``),
    cut after ``limit`` characters with the full length stated."""
    text = str(text)
    out = "".join(_esc(c) if unsafe_char(c) else c for c in text[:limit])
    if len(text) > limit:
        out += f"... ({len(text)} characters)"
    return out


def char_name(c):
    """'U+202E RIGHT-TO-LEFT OVERRIDE' (name where Unicode has one)."""
    name = unicodedata.name(c, "")
    return f"U+{ord(c):04X}" + (f" {name}" if name else "")
