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
import pandas as pd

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
    return {"file": file, "line": None if line is None else int(line), "message": message}


class InputError(Exception):
    """Raised with one or more :func:`reason` dicts."""

    def __init__(self, reasons):
        self.reasons = list(reasons)
        super().__init__("; ".join(r["message"] for r in self.reasons))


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
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError([reason(rel, None, f"file is not UTF-8 text ({e.reason} at byte "
                                 f"{e.start})")])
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
        extra = sorted(set(header) - set(columns))
        missing = [c for c in columns if c not in header]
        detail = []
        if missing:
            detail.append("missing " + ", ".join(missing))
        if extra:
            detail.append("unexpected " + ", ".join(extra))
        if not detail:
            detail.append("columns in the wrong order")
        raise InputError([reason(rel, n_comment + 1, f"header is '{','.join(header)}', "
                                 f"expected '{','.join(columns)}' ({'; '.join(detail)})")])
    first = n_comment + 2  # file line of the first data row
    body_lines = lines[n_comment + 1:]
    soft = []
    ncol = len(columns)
    if body_lines and body_lines[-1] == "":
        body_lines = body_lines[:-1]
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
    out = _parse_plain(body, len(body_lines), columns, text_columns)
    if out is not None:
        line_no = np.arange(first, first + len(body_lines))
    else:  # anything unusual: the careful path, which names every bad value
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
                rel, line_no[i], f"{c} value '{col.iloc[i]}' is not a finite number"),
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
    return Table(rel, out, line_no, n_comment, reasons=soft)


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


def pooled_robust_sigma(blocks):
    """1.4826 * median |x - block median| over every reading of every block, V."""
    return _pooled_sigma(_deviations(blocks))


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
    for k in range(0, max(x.size - min_keep, 0) + 1):
        if abs(block_trend(t[k:], x[k:])) <= threshold_V:
            return k
    return None


def _block_order_reasons(rel, seq, ln):
    """Reasons for a stroke/position sequence differing from FS 1..9, BS 9..1."""
    expected = [("FS", j) for j in range(1, 10)] + [("BS", j) for j in range(9, 0, -1)]
    got = [(a, b) for a, b, _, _ in seq]
    if got == expected:
        return []
    out = []
    missing = [e for e in expected if e not in got]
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
                after = [e for e in expected[expected.index((s, j)) + 1:] if e in got]
                line = ln[seq[got.index(after[0])][2]] if after else None
                out.append(reason(rel, line, f"{s} position {j} is missing"
                                  + (f" (expected before line {line})" if line else "")))
    for k, (a, b, s0, _) in enumerate(seq):
        if counts[(a, b)] > 1 and (a, b) in got[:k]:
            out.append(reason(rel, ln[s0], f"block {a} position {b} recorded a second time "
                              "(repeated block)"))
    if not out:
        # same blocks, wrong order: name the first departure
        present = [e for e in expected if e in got]
        for k, exp in enumerate(present):
            if got[k] != exp:
                out.append(reason(rel, ln[seq[k][2]], f"block {got[k][0]} position {got[k][1]}"
                                  f" is out of order; expected {exp[0]} position {exp[1]} here "
                                  "(FS 1..9 then BS 9..1)"))
                break
    return out[:MAX_REASONS_PER_FILE] or [reason(rel, None, "blocks not in the order FS 1..9 "
                                                 "then BS 9..1")]


def parse_cycle(raw, rel, cfg, range_V):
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

    Returns
    -------
    CycleData

    Raises
    ------
    InputError
        With every problem found in the file.
    """
    tab = read_table(raw, rel, CYCLE_COLUMNS, text_columns=("stroke",))
    c = tab.columns
    pos, stroke, v, ln = c["position"], c["stroke"], c["voltage_V"], tab.line
    reasons = list(tab.reasons)
    badpos = np.flatnonzero((pos != np.round(pos)) | (pos < 1) | (pos > 9))
    _capped(reasons, badpos, lambda i: reason(rel, ln[i], f"position {pos[i]:g} is not an "
                                              "integer 1..9"), rel, "bad positions")
    badst = np.flatnonzero(~np.isin(stroke, ("FS", "BS")))
    _capped(reasons, badst, lambda i: reason(rel, ln[i], f"stroke '{stroke[i]}' is not FS or "
                                             "BS"), rel, "bad strokes")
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
            bs.temp_C[j - 1] = np.median(c["temp_C"][s:e])
            bs.time_s[j - 1] = np.median(t_all[s:e])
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
        bs.noise_V = np.sqrt(ss / nn) if nn > 0 else float("nan")
        strokes[st] = bs
    if reasons:
        raise InputError(reasons)
    T = c["temp_C"]
    return CycleData(rel, strokes, float(T.mean()), float(T.min()), float(T.max()))


def parse_record(raw, rel, range_V, min_readings=10):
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

    Returns
    -------
    dict
        ``time_s`` (s), ``voltage_V`` (V), ``temp_C`` (degC) arrays of the
        valid readings, ``n_overload``, ``n_out_of_range``, ``file``.

    Raises
    ------
    InputError
    """
    tab = read_table(raw, rel, RECORD_COLUMNS)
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


SETPOINT_DIR = re.compile(r"\AT([+-]\d+)\Z")
CYCLE_FILE = re.compile(r"\Acycle([1-9]\d*)\.csv\Z")
LAUNCH_FILE = re.compile(r"\Alaunch([1-9]\d*)\.csv\Z")
