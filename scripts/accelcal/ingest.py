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

from .archive import refusal, show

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
    # imported here, not with the module: the issue job imports accelcal.runner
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
        reading-to-reading noise of p (:func:`accelcal.random_components.reading_noise`).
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


@dataclass
class CycleData:
    """A validated tumble cycle file: FS and BS statistics (temperatures in degC)."""

    file: str
    strokes: dict                   # {"FS": BlockStats, "BS": BlockStats}
    temp_mean_C: float
    temp_min_C: float
    temp_max_C: float


def robust_keep(x, k_mad, floor):
    """Mask of readings within ``k_mad`` robust sigmas of the median.

    Parameters
    ----------
    x : ndarray
        Readings, V.
    k_mad : float
        Threshold in robust standard deviations (1.4826 * MAD).
    floor : float
        Lower bound of the robust sigma, V: the voltmeter resolution, or the
        robust sigma pooled over the whole file (so a block whose own MAD
        happens to be small does not lose honest readings, and a block of
        identical readings does not flag its last digit as a spike).
    """
    return _keep_within(np.abs(x - _median(x)), k_mad, floor)


def _keep_within(dev, k_mad, floor):
    """:func:`robust_keep` from the absolute deviations from the median."""
    return dev <= k_mad * max(1.4826 * _median(dev), floor)


def _median(x):
    """``np.median`` of a non-empty 1-D array without NaN: the same value, less overhead."""
    s = np.sort(x)
    h = s.size // 2
    return s[h] if s.size % 2 else (s[h - 1] + s[h]) / 2.0


def _deviations(blocks):
    """|x - median(x)| of each block (None for blocks of fewer than 3 readings)."""
    return [np.abs(x - _median(x)) if x.size >= 3 else None for x in blocks]


def _pooled_sigma(devs):
    dev = [d for d in devs if d is not None]
    if not dev:
        return 0.0
    return float(1.4826 * _median(np.concatenate(dev)))


def block_trend(t, x):
    """Change of the least-squares line across the block, V (slope * duration)."""
    if x.size < 3:
        return 0.0
    span = t.max() - t.min()
    if span <= 0:
        return 0.0
    # closed-form least-squares slope on centred data (what np.polyfit(tc, x, 1) solves)
    tc = t - t.mean()
    slope = float(np.sum(tc * (x - x.mean()))) / float(np.sum(tc * tc))
    return float(slope * span)


def settle(t, x, threshold_V, min_keep):
    """Readings to drop from the start of a block so that the rest has settled.

    Parameters
    ----------
    t, x : ndarray
        Times (s) and readings (V) of the block.
    threshold_V : float
        Largest trend (V across the block) of a settled block.
    min_keep : int
        Fewest readings that may remain.

    Returns
    -------
    int or None
        Number of leading readings to drop (0 if settled), None if no trimming
        that keeps ``min_keep`` readings settles the block.
    """
    n_k = max(x.size - min_keep, 0) + 1
    if x.size < 3 or n_k == 1:
        return 0 if abs(block_trend(t, x)) <= threshold_V else None
    # the trend of every suffix from suffix sums (O(n), not a refit per k: a block of
    # 10^5 readings must not take minutes), then the exact trend of the candidates in order
    tt = np.asarray(t, float) - t[0]
    xx = np.asarray(x, float) - np.median(x)
    m = np.arange(x.size, 0, -1, dtype=float)
    S = lambda v: np.cumsum(v[::-1])[::-1]  # noqa: E731 - suffix sums
    st, sx = S(tt), S(xx)
    sxx = S(tt * tt) - st * st / m
    sxy = S(tt * xx) - st * sx / m
    span = tt[-1] - tt
    with np.errstate(divide="ignore", invalid="ignore"):
        approx = np.where((m >= 3) & (sxx > 0), sxy / sxx * span, 0.0)[:n_k]
    for k in np.flatnonzero(np.abs(approx) <= threshold_V * 1.01 + 1e-15):
        if abs(block_trend(t[k:], x[k:])) <= threshold_V:
            return int(k)
    return None


def _block_order_reasons(rel, seq, ln):
    """Reasons for a stroke/position sequence differing from FS 1..9, BS 9..1."""
    expected = [("FS", j) for j in range(1, 10)] + [("BS", j) for j in range(9, 0, -1)]
    got = [(a, b) for a, b, _, _ in seq]
    if got == expected:
        return []
    out = []
    got_set = set(got)
    missing = [e for e in expected if e not in got_set]
    counts = {}
    for g in got:
        counts[g] = counts.get(g, 0) + 1
    if missing:
        if got and got == expected[:len(got)]:
            names = ", ".join(f"{s} position {j}" for s, j in missing)
            if len(missing) == 9 and all(s == "BS" for s, _ in missing):
                names = "the back stroke BS (all positions)"
            return [reason(rel, ln[-1], f"file ends after line {ln[-1]} with {names} missing "
                           "(file cut short?)")]
        strokes = {s for s, _ in missing}
        for st in ("FS", "BS"):
            if st in strokes and not any(s == st for s, _ in got):
                out.append(reason(rel, None, f"the {'forward' if st == 'FS' else 'back'} "
                                  f"stroke {st} is missing entirely"))
        for s, j in missing:
            if any(s2 == s for s2, _ in got):
                # the line where it should have started: the next expected block present
                after = [e for e in expected[expected.index((s, j)) + 1:] if e in got_set]
                line = ln[seq[got.index(after[0])][2]] if after else None
                out.append(reason(rel, line, f"{s} position {j} is missing"
                                  + (f" (expected before line {line})" if line else "")))
    seen = set()
    for a, b, s0, _ in seq:     # one pass (a file of a million blocks must not take hours)
        if (a, b) in seen and len(out) <= MAX_REASONS_PER_FILE:
            out.append(reason(rel, ln[s0], f"block {a} position {b} recorded a second time "
                              "(repeated block)"))
        seen.add((a, b))
    if not out:
        # same blocks, wrong order: name the first departure
        present = [e for e in expected if e in got_set]
        for k, exp in enumerate(present):
            if got[k] != exp:
                out.append(reason(rel, ln[seq[k][2]], f"block {got[k][0]} position {got[k][1]}"
                                  f" is out of order; expected {exp[0]} position {exp[1]} here "
                                  "(FS 1..9 then BS 9..1)"))
                break
    return out[:MAX_REASONS_PER_FILE] or [reason(rel, None, "blocks not in the order FS 1..9 "
                                                 "then BS 9..1")]


def read_cycles(items):
    """:func:`read_tables` of tumble cycle files [(bytes, rel)]: for ``parse_cycle(table=)``."""
    return read_tables(items, CYCLE_COLUMNS, text_columns=("stroke",))


def parse_cycle(raw, rel, cfg, range_V, table=None):
    """Validate one tumble cycle file and compute its position means.

    Parameters
    ----------
    raw : bytes
    rel : str
        File path relative to the lot folder.
    cfg : dict
        ``ingest`` section of the config: ``min_readings``, ``spike_k_mad``,
        ``resolution_V`` (V), ``settle_threshold_V`` (V), ``settle_action``
        (``flag`` | ``trim`` | ``reject``).
    range_V : float
        Voltmeter range, V; readings beyond it are out of range.
    table : Table or InputError, optional
        What :func:`read_cycles` gave for ``raw`` (read with the serial's other
        cycle files); default: :func:`read_table` of ``raw``.

    Returns
    -------
    CycleData

    Raises
    ------
    InputError
        With every problem found in the file.
    """
    tab = read_table(raw, rel, CYCLE_COLUMNS, text_columns=("stroke",)) if table is None \
        else table
    if isinstance(tab, InputError):
        raise tab
    c = tab.columns
    pos, stroke, v, ln = c["position"], c["stroke"], c["voltage_V"], tab.line
    reasons = list(tab.reasons)
    badpos = np.flatnonzero((pos != np.round(pos)) | (pos < 1) | (pos > 9))
    _capped(reasons, badpos, lambda i: reason(rel, ln[i], f"position {pos[i]:g} is not an "
                                              "integer 1..9"), rel, "bad positions")
    badst = np.flatnonzero(~np.isin(stroke, ("FS", "BS")))
    _capped(reasons, badst, lambda i: reason(rel, ln[i], f"stroke '{show(stroke[i], 40)}' is "
                                             "not FS or BS"), rel, "bad strokes")
    if len(reasons) > len(tab.reasons):
        raise InputError(reasons)
    pos = pos.astype(int)
    # blocks = runs of equal (stroke, position)
    key = np.char.add(stroke.astype(str), pos.astype(str))
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    seq = [(stroke[s], int(pos[s]), s, e) for s, e in zip(starts, ends)]
    order = _block_order_reasons(rel, seq, ln)
    if order:
        raise InputError(reasons + order)
    strokes = {}
    over_all = v >= 0.99 * OVERLOAD_V
    oor_all = (~over_all) & (np.abs(v) > range_V)
    valid = ~(over_all | oor_all)
    t_all = c["time_s"]
    # the valid readings of each block (views where nothing is excluded) and their
    # deviations from the block median, shared by the pooled floor and the spike rule
    xs = [v[s:e] if valid[s:e].all() else v[s:e][valid[s:e]] for _, _, s, e in seq]
    devs = _deviations(xs)
    res_floor = max(cfg.get("resolution_V", 1e-8), _pooled_sigma(devs))
    action = cfg.get("settle_action", "flag")
    thr = cfg.get("settle_threshold_V", np.inf)
    nmin = cfg["min_readings"]
    k_mad = cfg.get("spike_k_mad", 6.0)
    for st in ("FS", "BS"):
        means = np.full(9, np.nan)
        n_used = np.zeros(9, int)
        bs = BlockStats(means, n_used)
        bs.temp_C, bs.time_s = np.full(9, np.nan), np.full(9, np.nan)
        ss, nn = 0.0, 0
        for (a, j, s, e), x, dev in zip(seq, xs, devs):
            if a != st:
                continue
            # read_table let no NaN through: _median gives np.median's bits, 648 calls a serial
            bs.temp_C[j - 1] = _median(c["temp_C"][s:e])
            bs.time_s[j - 1] = _median(t_all[s:e])
            tt = t_all[s:e]
            n_over = int(np.count_nonzero(over_all[s:e]))
            n_oor = int(np.count_nonzero(oor_all[s:e]))
            bs.n_overload += n_over
            bs.n_out_of_range += n_oor
            excl = []
            if n_over or n_oor:
                tt = tt[valid[s:e]]
            if n_over:
                excl.append(f"{n_over} overload")
            if n_oor:
                excl.append(f"{n_oor} out of range")
            if x.size >= 3:
                keep = _keep_within(dev, k_mad, res_floor)
                n_sp = x.size - int(np.count_nonzero(keep))
                if n_sp:
                    excl.append(f"{n_sp} spikes")
                    x, tt = x[keep], tt[keep]
                bs.n_spikes += n_sp
            where = f"{st} position {j} (lines {ln[s]}-{ln[e - 1]})"
            if x.size < nmin:
                why = f" after excluding {', '.join(excl)}" if excl else ""
                reasons.append(reason(rel, ln[s], f"{where}: {x.size} valid readings{why}, at "
                                      f"least {nmin} required"))
                continue
            trend = block_trend(tt, x)
            if abs(trend) > thr:
                if action == "reject":
                    reasons.append(reason(rel, ln[s], f"{where} has not settled: the reading "
                                          f"drifts {trend:.3g} V across the block (limit "
                                          f"{thr:g} V)"))
                    continue
                if action == "trim":
                    k = settle(tt, x, thr, nmin)
                    if k is None:
                        reasons.append(reason(rel, ln[s], f"{where} has not settled: the "
                                              f"reading drifts {trend:.3g} V across the block "
                                              f"and trimming its start leaves fewer than "
                                              f"{nmin} settled readings"))
                        continue
                    bs.n_trimmed += k
                    x, tt = x[k:], tt[k:]
                bs.unsettled.append(int(j))
            m = x.mean()
            means[j - 1] = m
            n_used[j - 1] = x.size
            ss += float(np.sum((x - m) ** 2))
            nn += x.size - 1
            bs.block_dev_V[int(j)] = x - m
        bs.noise_V = np.sqrt(ss / nn) if nn > 0 else float("nan")
        strokes[st] = bs
    if reasons:
        raise InputError(reasons)
    T = c["temp_C"]
    return CycleData(rel, strokes, float(T.mean()), float(T.min()), float(T.max()))


def read_records(items):
    """:func:`read_tables` of launch / ramp files [(bytes, rel)]: for ``parse_record(table=)``."""
    return read_tables(items, RECORD_COLUMNS)


def parse_record(raw, rel, range_V, min_readings=10, table=None):
    """Validate a stability launch or thermal ramp (``time_s,voltage_V,temp_C``).

    Overload codes and out-of-range readings are dropped and counted.

    Parameters
    ----------
    raw : bytes
    rel : str
        File path relative to the lot folder.
    range_V : float
        Voltmeter range, V.
    min_readings : int
        Fewest valid readings accepted.
    table : Table or InputError, optional
        What :func:`read_records` gave for ``raw``; default :func:`read_table`.

    Returns
    -------
    dict
        ``time_s`` (s), ``voltage_V`` (V), ``temp_C`` (degC) arrays of the
        valid readings, ``n_overload``, ``n_out_of_range``, ``file``.

    Raises
    ------
    InputError
    """
    tab = read_table(raw, rel, RECORD_COLUMNS) if table is None else table
    if isinstance(tab, InputError):
        raise tab
    if tab.reasons:
        raise InputError(tab.reasons)
    c = tab.columns
    v = c["voltage_V"]
    over = v >= 0.99 * OVERLOAD_V
    oor = (~over) & (np.abs(v) > range_V)
    keep = ~(over | oor)
    if keep.sum() < min_readings:
        raise InputError([reason(rel, None, f"only {int(keep.sum())} valid readings "
                                 f"({int(over.sum())} overload, {int(oor.sum())} out of "
                                 f"range), at least {min_readings} required")])
    return {"time_s": c["time_s"][keep], "voltage_V": v[keep], "temp_C": c["temp_C"][keep],
            "n_overload": int(over.sum()), "n_out_of_range": int(oor.sum()), "file": rel}


#: Setpoint folders exactly as the contract writes them: sign, whole degC in ASCII digits
#: without leading zeros (T+20, T-40, T+0).  T+020, T20, T-0 or full-width digits are
#: refused, not guessed (re.ASCII: \d would match any script's digits).
SETPOINT_DIR = re.compile(r"\AT(\+0|[+-][1-9][0-9]{0,2})\Z", re.ASCII)
CYCLE_FILE = re.compile(r"\Acycle([1-9][0-9]{0,3})\.csv\Z", re.ASCII)
LAUNCH_FILE = re.compile(r"\Alaunch([1-9][0-9]{0,3})\.csv\Z", re.ASCII)
#: Entries a serial folder may hold (thermal is optional).
SERIAL_ENTRIES = ("stability", "thermal", "tumble")
#: Longest time span of a stability launch or thermal ramp, s (30 days; a stand's
#: longest launch is hours): bounds the memory of the window and Allan grids.
MAX_RECORD_SPAN_S = 30 * 86400.0
#: A launch's time grid (span / median step) may be at most this many times its
#: number of readings: holes left by excluded readings are filled for the Allan
#: deviation, a record mostly made of holes is not a launch.
MAX_GRID_FACTOR = 2.0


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


def setpoint_dir_problem(name, kind):
    """Why an entry of a mount folder is not a run folder (message)."""
    if SETPOINT_DIR.match(name):
        return f"'{name}' {refusal(kind, 'a setpoint folder')}"
    m = _LOOSE_SETPOINT.match(name)
    if m:
        t = int(m.group(2))        # int() reads full-width digits too: only for the hint
        canon = f"T{'-' if m.group(1) == '-' and t else '+'}{t}"
        why = ("its digits are not ASCII digits" if not m.group(2).isascii() else
               "it has no sign" if not m.group(1) else "it has leading zeros"
               if m.group(2).startswith("0") and m.group(2) != "0" else "not the canonical form")
        return (f"'{show(name, 40)}' is not a setpoint folder name as the archive format writes "
                f"them (T+20, T-40, T+0): {why}; not guessed (rename it {canon} if "
                f"{canon[1:]} degC is meant)")
    return f"'{show(name, 60)}' is not a setpoint folder like T+20 or T-40"


def _file_name_hint(name, regex, pattern):
    """Why ``name`` is not a ``pattern`` file, when it nearly is one (else None)."""
    stem = pattern.split("<")[0]
    if regex.match(name.lower()):
        return (f"'{show(name, 60)}' is not a {pattern} file: file names are case-sensitive "
                f"(expected '{name.lower()}')")
    m = re.match(rf"\A{stem}\s*(\d+)\.csv\Z", name, re.IGNORECASE)
    if m:
        return (f"'{show(name, 60)}' is not a {pattern} file: numbers are written in ASCII "
                "digits without leading zeros, counting from 1 (cycle1.csv); not guessed")
    return None


def _cap_entries(reasons, rel_dir):
    """At most MAX_REASONS_PER_FILE reasons about the entries of one folder, then a count
    (a folder of a million stray files must not make a rejected.json of a million lines)."""
    if len(reasons) <= MAX_REASONS_PER_FILE:
        return reasons
    return reasons[:MAX_REASONS_PER_FILE] + [reason(rel_dir, None, f"... and "
                                                    f"{len(reasons) - MAX_REASONS_PER_FILE} "
                                                    "more unexpected entries in this folder")]


def run_files(entries, rel_dir, regex, pattern):
    """Numbered data files of a folder (cycles of a run, launches) and the reasons for the rest.

    Parameters
    ----------
    entries : list of (name, kind)
        :func:`accelcal.archive.list_dir` of the folder (hidden entries left out).
    rel_dir : str
        The folder relative to the lot folder.
    regex : re.Pattern
        ``CYCLE_FILE`` or ``LAUNCH_FILE``.
    pattern : str
        'cycle<c>.csv' or 'launch<n>.csv', for messages.

    Returns
    -------
    ({number: name}, reasons)
        Every entry with a data file's name is taken (the reader refuses a link,
        FIFO, socket, device or folder by name, never opening it); a near miss
        (``cycle1.CSV``, ``cycle01.csv``) is named with what it should be; anything
        else is an unexpected entry.
    """
    files, reasons = {}, []
    for name, kind in entries:
        rel = f"{rel_dir}/{name}"
        m = regex.match(name)
        if m:
            # taken whatever it is: SerialInputs.read refuses a link, FIFO, device or
            # folder by name without opening it (and the numbering has no false gap)
            files[int(m.group(1))] = name
        else:
            reasons.append(reason(rel, None, _file_name_hint(name, regex, pattern) or (
                f"unexpected {kind} '{show(name, 60)}' in {rel_dir.split('/', 1)[-1]} (only "
                f"{pattern} files belong there)")))
    return files, _cap_entries(reasons, rel_dir)


def serial_folder_reasons(entries, serial):
    """Reasons for entries of a serial's folder other than tumble/, stability/, thermal/."""
    out = []
    for name, kind in entries:
        if name in SERIAL_ENTRIES:
            continue                       # their kind is checked where they are used
        hint = (f" (names are case-sensitive: '{name.lower()}'?)"
                if name.lower() in SERIAL_ENTRIES else "")
        out.append(reason(f"{serial}/{name}", None, f"unexpected {kind} '{show(name, 60)}' in "
                          f"the serial's folder (only tumble/, stability/ and thermal/ belong "
                          f"there){hint}"))
    return _cap_entries(out, serial)


def thermal_reasons(tdir, rel_dir):
    """(reasons, path of ramp.csv or None) of the optional thermal/ folder."""
    from .archive import list_dir, lstat_kind

    kind, _ = lstat_kind(tdir)
    if kind is None:
        return [], None
    if kind != "folder":
        return [reason(rel_dir, None, f"thermal {refusal(kind, 'a folder')}")], None
    out, ramp = [], None
    for name, k in list_dir(tdir):
        if name == "ramp.csv" and k == "regular file":
            ramp = tdir / name
        elif name == "ramp.csv":
            out.append(reason(f"{rel_dir}/{name}", None, f"ramp.csv {refusal(k)}"))
        else:
            hint = " (file names are case-sensitive: 'ramp.csv'?)" if name.lower() == \
                "ramp.csv" else ""
            out.append(reason(f"{rel_dir}/{name}", None, f"unexpected {k} '{show(name, 60)}' "
                              f"in thermal/ (only ramp.csv belongs there){hint}"))
    return _cap_entries(out, rel_dir), ramp


def launch_reasons(launches, T0, max_offset_C):
    """Reasons against stability launches that parsed but cannot be used as launches.

    * mean temperature further than ``max_offset_C`` from the reference temperature
      T0: the random components are characteristics at T0 (refused, not flagged: a
      launch at another temperature measures another bias, and its k0L / k0D would
      be certified against the limits at T0);
    * longer than MAX_RECORD_SPAN_S;
    * not on a regular time grid (the Allan deviation needs one: readings at
      multiples of the median step, within a quarter step) or mostly holes (the grid
      longer than MAX_GRID_FACTOR times the readings).

    Parameters
    ----------
    launches : list of dict
        :func:`parse_record` results (``time_s`` s, ``temp_C`` degC, ``file``).
    T0, max_offset_C : float
        Reference temperature and the largest offset of a launch's mean from it, degC.
    """
    out = []
    for L in launches:
        t, T, rel = L["time_s"], L["temp_C"], L["file"]
        mean_T = float(np.mean(T))
        if abs(mean_T - T0) > max_offset_C:
            out.append(reason(rel, None, f"stability launch recorded at {mean_T:.2f} degC mean, "
                              f"{mean_T - T0:+.2f} degC from the reference temperature "
                              f"{T0:g} degC (limit {max_offset_C:g} degC): the random "
                              "components are certified at the reference temperature; "
                              "chamber not at T0, or the file of another run?"))
        span = float(t[-1] - t[0])
        if span > MAX_RECORD_SPAN_S:
            out.append(reason(rel, None, f"launch spans {span / 86400:.1f} days, more than any "
                              f"launch can ({MAX_RECORD_SPAN_S / 86400:.0f} days limit): "
                              "time_s in another unit, or damaged?"))
            continue
        if t.size < 2:
            continue
        d = np.diff(t)
        dt = float(np.median(d))
        k = (t - t[0]) / dt
        ki = np.rint(k)
        if np.any(np.abs(k - ki) > 0.25) or np.any(np.diff(ki) <= 0):
            i = int(np.flatnonzero((np.abs(k - ki) > 0.25)[1:] | (np.diff(ki) <= 0))[0]) + 1
            out.append(reason(rel, None, f"readings are not on a regular time grid (step "
                              f"{dt:g} s; time_s {t[i]:g} is off it): the Allan deviation "
                              "needs evenly spaced readings"))
        elif ki[-1] + 1 > MAX_GRID_FACTOR * t.size:
            out.append(reason(rel, None, f"launch has {t.size} valid readings over "
                              f"{int(ki[-1]) + 1} sample steps of {dt:g} s: more holes than "
                              "readings (gaps in the record)"))
    return out
