"""The plain-text coefficient block for the navigation system, and its two-column layout
on the certificate (one ``key = value  # unit`` line per coefficient, a CRC-32 last line).
"""
from __future__ import annotations

NAV_CHARS_PER_LINE = 60   # a column of the certificate's block holds 63 characters


def _nav_wrapped(line):
    """Printed rows of one line of the coefficient block (+ 1 where it wraps: breaks fall
    at spaces, not at the edge of the column)."""
    n = -(-len(line) // NAV_CHARS_PER_LINE)
    return 1 if n <= 1 else n + 1


def nav_rows(block):
    """Half of the printed rows of the coefficient block, rounded up.

    A line longer than a column (a long lot or serial name in the comment)
    counts as the rows it wraps to, so the last line (the CRC) is never
    pushed out of the box.

    Returns
    -------
    int
        Printed rows of the taller column.

    Parameters
    ----------
    block : str
        :func:`nav_block` text.
    """
    return -(-sum(_nav_wrapped(line) for line in block.splitlines()) // 2)


def nav_columns(block):
    """The coefficient block as two columns filled in order: ``left``, ``right``, ``rows``.

    The left column takes the first lines up to :func:`nav_rows` printed rows (at
    least one line), the right one the rest; ``rows`` (the box's height in lines) is
    the longer of the two.  A line is never split between the columns.  The
    certificate prints them as two blocks side by side (templates/certificate.css
    ``pre.nav``), which draws what CSS columns filled to that height drew
    (tests/test_certificate.py compares the pixels) at about a tenth of a
    certificate's PDF time: WeasyPrint lays multi-column content out column by
    column, more than once (docs/performance.md).

    Returns
    -------
    dict
        ``left``, ``right`` (text) and ``rows`` (int).

    Parameters
    ----------
    block : str
        :func:`nav_block` text.
    """
    lines = block.splitlines()
    half = nav_rows(block)
    used, k = 0, 0
    while k < len(lines) and (k == 0 or used + _nav_wrapped(lines[k]) <= half):
        used += _nav_wrapped(lines[k])
        k += 1
    rest = sum(_nav_wrapped(line) for line in lines[k:])
    return {"left": "\n".join(lines[:k]), "right": "\n".join(lines[k:]),
            "rows": max(used, rest, 1)}


def nav_block(res):
    """Plain-text coefficient block for loading into the navigation system.

    One ``key = value  # unit`` line per coefficient (full double precision,
    ``null`` where not determined), comment lines naming the certificate, and
    a last line ``crc32 = XXXXXXXX`` over every preceding line joined with
    newlines (zlib CRC-32), so a loader can detect a transcription error.

    Returns
    -------
    str
        The block, with a CRC-32 last line.

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).
    """
    import zlib

    c = res["coefficients"]
    lines = [f"# {res['certificate_id']}  {res['product']} s/n {res['serial']}  lot {res['lot']}",
             f"# T0 = {res['reference_temperature_C']} degC; accelerations in g_n = "
             "9.80665 m/s^2"]
    for k, e in c.items():
        v = "null" if e["value"] is None else repr(e["value"])
        lines.append(f"{k:<17}= {v:<24} # {e['unit']}")
    crc = zlib.crc32("\n".join(lines).encode()) & 0xFFFFFFFF
    lines.append(f"crc32            = {crc:08X}")
    return "\n".join(lines)
