"""Layout rules of the archive: what a serial (or lot) name may be.

Names are checked before any is used as a path: ``[A-Za-z0-9][A-Za-z0-9._-]*``, at
most :data:`MAX_NAME_CHARS` characters, never the name of a file the pipeline writes
(:data:`RESERVED_NAMES`).
"""
from __future__ import annotations

import re

from .safe_text import show

#: Longest serial (and lot) name, characters: far above any stand's serials (AL15-00123),
#: far below the file-system limit of 255 bytes a name (outputs are folders named so).
MAX_NAME_CHARS = 64
#: Allowed serial (and lot) names; \\A..\\Z so that a trailing newline does not match.
SERIAL_RE = re.compile(r"\A[A-Za-z0-9][A-Za-z0-9._-]{0,%d}\Z" % (MAX_NAME_CHARS - 1))
#: Names a serial may not have: files and folders the pipeline writes next to the
#: serials' output folders (results/<lot>/...) or next to the lots (the register).
RESERVED_NAMES = ("rejected.json", "lot-summary.csv", "lot-summary.html", "lot-summary.log",
                  "register.sqlite", "register.sqlite-journal", "register.sqlite-wal",
                  "register.sqlite-shm", "results.json", "certificate.pdf")


def serial_name_problem(name):
    """Why ``name`` cannot be a serial (or lot) name, or None.

    Outside ``[A-Za-z0-9][A-Za-z0-9._-]*``, longer than MAX_NAME_CHARS, or the name
    of a file the pipeline writes (``rejected.json``, ``lot-summary.csv``,
    ``register.sqlite`` ..., compared without case: case-insensitive file systems).
    """
    if not isinstance(name, str):
        return f"serial name {show(repr(name), 60)} is not text"
    if len(name) > MAX_NAME_CHARS:
        return (f"serial name of {len(name)} characters ('{show(name, 40)}'), at most "
                f"{MAX_NAME_CHARS}")
    if not SERIAL_RE.match(name):
        return (f"serial name {show(repr(name), 80)} is not allowed (letters, digits, . _ - "
                "only, starting with a letter or digit)")
    if name.lower() in RESERVED_NAMES:
        return (f"serial name '{name}' is the name of an output file of the pipeline "
                f"(results/<lot>/{name} or the register); a serial cannot be called so")
    return None
