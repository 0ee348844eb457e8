"""Reading and validating the stand's CSV files (archive format v1).

Every problem is reported as a :func:`reason` naming the file (relative to the
lot folder) and the 1-based line, so a line operator can open the file and
look.  Nothing here writes anywhere.

Parsing uses pandas' C reader on the whole file; only the lines it flags are
looked at individually.  A file is checked completely before it is rejected,
so one rejection lists every problem found in it (up to
``MAX_REASONS_PER_FILE`` per kind, then a count of the rest).

Rules (see docs/validation.md):

* header exactly as the contract, comment lines (``#``) only above it;
* every row has the right number of fields, every numeric field is a finite
  number;
* ``time_s`` strictly increases (a repeated row, rows out of order or time
  going backwards are each named);
* the file ends with a line end; a file that does not was cut short, even
  when its last row happens to parse (the cut may be inside a number);
* tumble cycles: blocks FS 1..9 then BS 9..1, nothing missing, repeated or
  out of order;
* readings: the overload code and values beyond the voltmeter range are
  excluded and counted, spikes are removed by a median/MAD rule and counted,
  a block that has not settled is flagged, trimmed or rejected (config), and a
  block is rejected only when fewer than ``min_readings`` remain.
"""
from __future__ import annotations

import io
import re
from dataclasses import dataclass, field

import numpy as np

from ..archive.safe_text import show

OVERLOAD_V = 9.9e37
CYCLE_COLUMNS = ("time_s", "position", "stroke", "voltage_V", "temp_C")
RECORD_COLUMNS = ("time_s", "voltage_V", "temp_C")
MAX_REASONS_PER_FILE = 10


def reason(file, line, message):
    """A rejection reason as written to rejected.json.

    Parameters
    ----------
    file : str or None
        Path relative to the lot folder (None when no file is concerned).
    line : int or None
        1-based line in that file (None when none applies).
    message : str
        Text a line operator understands.

    Returns
    -------
    dict
        ``{file, line, message}``, the archive's text shown safely.
    """
    # text from the archive (file names, values) is shown escaped and bounded, so that
    # rejected.json and the lot summary never carry control characters, bidi overrides or
    # lone surrogates (from undecodable file names)
    return {"file": None if file is None else show(file, 300),
            "line": None if line is None else int(line), "message": show(message, 2000)}


class InputError(Exception):
    """Raised with one or more :func:`reason` dicts."""

    def __init__(self, reasons):
        self.reasons = list(reasons)
        super().__init__("; ".join(r["message"] for r in self.reasons))

    def __reduce__(self):
        # pickled with its reasons (multiprocessing sends exceptions between processes)
        return (type(self), (self.reasons,))


def _capped(reasons, items, make, rel, what):
    """Append ``make(i)`` for the first items, then one line counting the rest."""
    items = list(items)
    for i in items[:MAX_REASONS_PER_FILE]:
        reasons.append(make(i))
    if len(items) > MAX_REASONS_PER_FILE:
        reasons.append(reason(rel, None, f"... and {len(items) - MAX_REASONS_PER_FILE} more "
                              f"{what} in this file"))


@dataclass
class Table:
    """A parsed CSV: numeric columns plus the 1-based file line of every row.

    ``reasons`` holds problems that do not stop parsing (a missing final line
    end, a cut last row that was dropped); the caller adds its own checks and
    rejects the file if any reason exists.
    """

    file: str
    columns: dict
    line: np.ndarray
    n_comment_lines: int
    sha256: str = ""
    reasons: list = field(default_factory=list)


def read_table(raw: bytes, rel: str, columns, text_columns=()):
    """Parse one CSV of the archive with strict checks.

    Parameters
    ----------
    raw : bytes
        File content.
    rel : str
        Path relative to the lot folder (used in messages).
    columns : sequence of str
        The exact header expected.
    text_columns : sequence of str
        Columns kept as text (e.g. ``stroke``); the others must be numeric.

    Returns
    -------
    Table
        With ``reasons`` possibly non-empty (file cut short): the caller must
        reject the file then, after adding its own findings.

    Raises
    ------
    InputError
        For a wrong header, wrong field count, non-numeric/NaN values, time not
        strictly increasing, or an empty body.
    """
    prep = _prepare_table(raw, rel, columns)
    return _finish_table(prep, _parse_plain(prep.body, prep.n_rows, columns, text_columns),
                         columns, text_columns)


def read_tables(items, columns, text_columns=()):
    """:func:`read_table` of several files of one layout, numbers converted in one pass.

    Parameters
    ----------
    items : sequence of (bytes, str)
        (content, path relative to the lot folder) of each file.
    columns, text_columns
        As for :func:`read_table`.

    Returns
    -------
    list
        Per file, in order, what :func:`read_table` gives: its :class:`Table`,
        or the :class:`InputError` it raises.

    The bodies of the files that pass the text checks are converted by one call
    of the C reader (≈ 0.1 ms instead of ≈ 0.5 ms of pandas' set-up a file).
    The reader converts every field on its own, so each file's rows get the
    values its own pass would give; the checks of :func:`_parse_plain` hold for
    the joined body exactly when they hold for every file.  Quotes are the only
    thing that could join lines across files: with any, or when the joined pass
    declines, every file is converted on its own.
    """
    preps = []
    for raw, rel in items:
        try:
            preps.append(_prepare_table(raw, rel, columns))
        except InputError as e:
            preps.append(e)
    ok = [p for p in preps if not isinstance(p, InputError)]
    joined = None
    if len(ok) > 1 and not any('"' in p.body for p in ok):
        joined = _parse_plain("\n".join(p.body for p in ok), sum(p.n_rows for p in ok),
                              columns, text_columns)
    parts, start = [], 0
    for p in ok:
        if joined is None:
            parts.append(_parse_plain(p.body, p.n_rows, columns, text_columns))
        else:   # views of disjoint rows
            parts.append({c: v[start:start + p.n_rows] for c, v in joined.items()})
            start += p.n_rows
    parts = iter(parts)
    out = []
    for p in preps:
        if isinstance(p, InputError):
            out.append(p)
            continue
        try:
            out.append(_finish_table(p, next(parts), columns, text_columns))
        except InputError as e:
            out.append(e)
    return out


@dataclass
class _Prepared:
    """A CSV past its text checks (header, line ends, field counts), before conversion."""

    rel: str
    body: str
    body_lines: list
    n_rows: int
    first: int
    n_comment: int
    soft: list


def _prepare_table(raw, rel, columns):
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError([_not_utf8(raw, e, rel)]) from None
    cr = text.find("\r")
    while cr >= 0 and text.startswith("\r\n", cr):
        cr = text.find("\r", cr + 2)
    if cr >= 0:
        line = text[:cr].count("\n") + 1
        what = ("the file's lines end with CR only (old Mac format): lines must end with LF "
                "(or CR LF); re-export the file" if "\n" not in text else
                "carriage return (CR) without a line feed inside the line: lines must end with "
                "LF (or CR LF)")
        raise InputError([reason(rel, line, what)])
    if "\x00" in text:
        line = text[:text.index("\x00")].count("\n") + 1
        raise InputError([reason(rel, line, "file contains NUL bytes (not a text file, or "
                                 "damaged)")])
    lines = text.split("\n")
    n_comment = 0
    while n_comment < len(lines) and lines[n_comment].startswith("#"):
        n_comment += 1
    if n_comment >= len(lines) or not lines[n_comment].strip():
        raise InputError([reason(rel, n_comment + 1, "missing header line "
                                 f"'{','.join(columns)}' (empty or cut-short file?)")])
    header = [h.strip() for h in lines[n_comment].rstrip("\r").split(",")]
    if header != list(columns):
        raise InputError([reason(rel, n_comment + 1, _header_message(header, columns))])
    first = n_comment + 2  # file line of the first data row
    body_lines = lines[n_comment + 1:]
    soft = []
    ncol = len(columns)
    if body_lines and body_lines[-1] == "":
        body_lines = body_lines[:-1]
        n_blank = 0
        while n_blank < len(body_lines) and not body_lines[-1 - n_blank].strip():
            n_blank += 1
        if n_blank:
            # named once, as what it is (not as an empty line "inside the data")
            at = first + len(body_lines) - n_blank
            soft.append(reason(rel, at, f"{n_blank} empty line{'s' if n_blank > 1 else ''} at "
                               f"the end of the file (from line {at}): the stand writes none; "
                               "was the file edited?"))
            body_lines = body_lines[:len(body_lines) - n_blank]
    elif body_lines:
        last = first + len(body_lines) - 1
        if body_lines[-1].count(",") != ncol - 1:
            nf = body_lines[-1].count(",") + 1
            soft.append(reason(rel, last, f"row has {nf} fields, expected {ncol} (file cut "
                               "short?)"))
            body_lines = body_lines[:-1]
        else:
            soft.append(reason(rel, last, "last line has no line end: file cut short (the "
                               "last value may be truncated)"))
    if not body_lines:
        raise InputError(soft + [reason(rel, first, "no data rows")])
    # field count, vectorised: commas per line
    body = "\n".join(body_lines)
    commas = _commas_per_line(body, len(body_lines))
    bad = np.flatnonzero(commas != ncol - 1)
    reasons = []

    def field_reason(i):
        s = body_lines[i].strip()
        if not s:
            return reason(rel, first + i, "empty line inside the data")
        if s.startswith("#"):
            return reason(rel, first + i, "comment line inside the data (comments are only "
                          "allowed above the header)")
        return reason(rel, first + i, f"row has {int(commas[i]) + 1} fields, expected {ncol}")

    _capped(reasons, bad, field_reason, rel, "rows with a wrong field count")
    if reasons:
        raise InputError(soft + reasons)
    return _Prepared(rel, body, body_lines, len(body_lines), first, n_comment, soft)


def _finish_table(prep, out, columns, text_columns):
    """Columns of ``prep`` (``out`` from :func:`_parse_plain`, or None: the careful path)
    and the row checks that need the values."""
    rel, body, body_lines, first = prep.rel, prep.body, prep.body_lines, prep.first
    soft, reasons = prep.soft, []
    if out is not None:
        line_no = np.arange(first, first + len(body_lines))
    else:  # anything unusual: the careful path, which names every bad value
        import pandas as pd

        df = pd.read_csv(io.StringIO(body), header=None, names=list(columns),
                         dtype=str, skip_blank_lines=False, engine="c", na_filter=False)
        out = {}
        line_no = np.arange(first, first + len(df))
        for c in columns:
            col = df[c].str.strip()
            if c in text_columns:
                out[c] = col.to_numpy()
                continue
            vals = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
            badv = np.flatnonzero(~np.isfinite(vals))
            _capped(reasons, badv, lambda i, c=c, col=col: reason(
                rel, line_no[i], f"{c} value '{show(col.iloc[i], 40)}' is not a finite "
                "number"),
                rel, f"non-numeric {c} values")
            out[c] = vals
        if reasons:
            raise InputError(soft + reasons)
    t = out["time_s"]
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)

    def time_reason(i):
        same_row = all(out[c][i] == out[c][i + 1] for c in columns)
        what = "duplicated row" if same_row else (
            "time repeats" if dt[i] == 0 else "time goes backwards (rows out of order?)")
        return reason(rel, line_no[i + 1], f"{what}: time_s {t[i + 1]:g} after {t[i]:g} on "
                      f"line {line_no[i]}")

    _capped(reasons, back, time_reason, rel, "rows where time does not increase")
    if reasons:
        raise InputError(soft + reasons)
    return Table(rel, out, line_no, prep.n_comment, reasons=soft)


def _commas_per_line(body, n_lines):
    """Number of ',' on each of the ``n_lines`` lines of ``body`` (joined by '\\n')."""
    b = np.frombuffer(body.encode("utf-8", "surrogatepass"), np.uint8)
    nl = np.flatnonzero(b == 10)
    assert nl.size == n_lines - 1
    bounds = np.concatenate(([0], nl, [b.size]))
    return np.diff(np.searchsorted(np.flatnonzero(b == 44), bounds))


def _parse_plain(body, n_rows, columns, text_columns):
    """Columns of a well-formed CSV body in one pass of the C reader, or None.

    The numeric columns are converted by the reader itself, which gives the
    same values as the careful path's text columns + ``pd.to_numeric`` for
    the values let through here (tests/test_fast_paths.py compares the two
    on random files).  None (the caller then takes the careful path, which
    names every bad value) when the reader fails, the shape differs, a value
    is not finite, a text value has surrounding whitespace, or a value is
    one the two conversions treat differently: a leading '+' (to_numeric
    rounds some such strings differently), an integer beyond 2^53 or a
    negative zero (to_numeric converts all-integer columns as integers).
    """
    if "+" in body and body.count("+") != body.count("e+") + body.count("E+"):
        return None
    # imported here, not with the module: the issue job imports accelcal.run.batch_job
    # (and so this module) but reads no CSV, and pandas costs ~0.25 s to import
    import pandas as pd

    try:  # columns by position (no column index of names to build)
        df = pd.read_csv(io.StringIO(body), header=None,
                         dtype={i: (object if c in text_columns else np.float64)
                                for i, c in enumerate(columns)},
                         skip_blank_lines=False, engine="c", na_filter=False)
    except (ValueError, TypeError, OverflowError, pd.errors.ParserError):
        return None
    if df.shape != (n_rows, len(columns)):
        return None
    out = {}
    for i, c in enumerate(columns):
        if c in text_columns:
            col = df[i].to_numpy()
            if not all(isinstance(x, str) and x == x.strip() for x in set(col)):
                return None                         # leave any stripping to the careful path
            out[c] = col
            continue
        v = df[i].to_numpy(dtype=float)
        if not np.all(np.abs(v) < 2.0 ** 53) or np.any(np.signbit(v) & (v == 0.0)):
            return None
        out[c] = v
    return out


@dataclass
class BlockStats:
    """Per-position statistics of one stroke.

    Attributes
    ----------
    mean_V : ndarray, shape (9,)
        Position means, V (NaN where rejected).
    n_used : ndarray of int, shape (9,)
        Readings used per position.
    n_overload, n_out_of_range, n_spikes, n_trimmed : int
        Readings excluded: overload code, beyond the voltmeter range, spikes
        (robust rule), settling readings trimmed from the start of a block.
    unsettled : list of int
        Positions whose block had not settled and was kept (``flag``) or
        trimmed (``trim``).
    noise_V : float
        Pooled within-block standard deviation, V.
    block_dev_V : dict
        {position: deviations (V) of the readings used from the block mean}: the
        reading-to-reading noise of p
        (:func:`accelcal.science.run_statistics.reading_noise`).
    temp_C, time_s : ndarray, shape (9,)
        Median temperature (degC) and median time (s) of each position block,
        over all its rows (a median: one bad temperature reading does not move
        it); the drift correction and the drift rate of a run use them.
    """

    mean_V: np.ndarray
    n_used: np.ndarray
    n_overload: int = 0
    n_out_of_range: int = 0
    n_spikes: int = 0
    n_trimmed: int = 0
    unsettled: list = field(default_factory=list)
    noise_V: float = float("nan")
    temp_C: np.ndarray = None
    time_s: np.ndarray = None
    block_dev_V: dict = field(default_factory=dict)


def _not_utf8(raw, e, rel):
    """The reason for a file that is not UTF-8: the line and the byte."""
    line = raw[:e.start].count(b"\n") + 1
    byte = raw[e.start]
    hint = ""
    if byte >= 0xA0:
        hint = f"; in Latin-1 it would be '{show(bytes([byte]).decode('latin-1'))}'"
    return reason(rel, line, f"line {line} is not UTF-8 text: byte 0x{byte:02X} ({e.reason}"
                  f"{hint}); the archive's files are UTF-8: re-export the file as UTF-8")


def _header_message(header, columns):
    """What is wrong with a header, in words."""
    shown = show(",".join(header), 200)
    expected = ",".join(columns)
    if header[-1] == "" and header[:-1] == list(columns):
        return (f"header '{shown}' ends with a comma (an empty column name after "
                f"{columns[-1]}); expected '{expected}'")
    extra = sorted(set(header) - set(columns))
    missing = [c for c in columns if c not in header]
    detail = []
    if missing:
        detail.append("missing " + ", ".join(missing))
    if "" in extra:
        detail.append("an empty column name (a stray comma?)")
        extra.remove("")
    if extra:
        detail.append("unexpected " + ", ".join(show(x, 40) for x in extra[:10]))
    if not detail:
        detail.append("columns in the wrong order")
    return f"header is '{shown}', expected '{expected}' ({'; '.join(detail)})"


_LOOSE_SETPOINT = re.compile(r"\A[Tt]\s*([+-]?)\s*(\d+)\Z")   # \d: any script's digits
