"""The stand's data files: tumble cycles (blocks FS 1..9 then BS 9..1) and bias records.

:func:`parse_cycle` / :func:`read_cycles` turn cycle files into per-position block
statistics (:class:`CycleData`, voltages in V, temperatures in degC, times in s);
:func:`parse_record` / :func:`read_records` read launch and thermal records.  Bad data
is an :class:`~accelcal.ingest.csv_tables.InputError` naming file and line.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..archive.safe_text import show
from . import history
from .csv_tables import (
    CYCLE_COLUMNS,
    MAX_REASONS_PER_FILE,
    OVERLOAD_V,
    RECORD_COLUMNS,
    BlockStats,
    InputError,
    _capped,
    read_table,
    read_tables,
    reason,
)
from .robust_stats import _deviations, _keep_within, _pooled_sigma, block_trend


@dataclass
class CycleData:
    """A validated tumble cycle file: FS and BS statistics (temperatures in degC)."""

    file: str
    strokes: dict                   # {"FS": BlockStats, "BS": BlockStats}
    temp_mean_C: float
    temp_min_C: float
    temp_max_C: float
    started_utc_s: float | None = None   #: POSIX time of ``# started_utc:``, s (None: none)
    started_utc_line: int | None = None  #: its line in the file
    duration_s: float = 0.0              #: last time_s of the file, s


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
    """:func:`read_tables` of tumble cycle files [(bytes, rel)]: for ``parse_cycle(table=)``.

    Parameters
    ----------
    items : list of (bytes, str)
        Cycle files' contents and names relative to the lot folder.

    Returns
    -------
    list
        One :class:`accelcal.ingest.csv_tables.Table` (or InputError) per item.
    """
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
    reasons = list(tab.reasons)
    seq = _cycle_blocks(tab, rel, reasons)
    v = c["voltage_V"]
    over_all = v >= 0.99 * OVERLOAD_V
    oor_all = (~over_all) & (np.abs(v) > range_V)
    valid = ~(over_all | oor_all)
    # the valid readings of each block (views where nothing is excluded) and their
    # deviations from the block median, shared by the pooled floor and the spike rule
    xs = [v[s:e] if valid[s:e].all() else v[s:e][valid[s:e]] for _, _, s, e in seq]
    devs = _deviations(xs)
    rule = {"floor": max(cfg.get("resolution_V", 1e-8), _pooled_sigma(devs)),
            "action": cfg.get("settle_action", "flag"),
            "thr": cfg.get("settle_threshold_V", np.inf), "nmin": cfg["min_readings"],
            "k_mad": cfg.get("spike_k_mad", 6.0)}
    masks = (over_all, oor_all, valid)
    strokes = {st: _stroke_stats(st, seq, xs, devs, tab, masks, rel, rule, reasons)
               for st in ("FS", "BS")}
    if reasons:
        raise InputError(reasons)
    T = c["temp_C"]
    t0, t0_line = history.started_utc(raw, rel)
    return CycleData(rel, strokes, float(T.mean()), float(T.min()), float(T.max()),
                     t0, t0_line, float(c["time_s"][-1]))


def _cycle_blocks(tab, rel, reasons):
    """The blocks (stroke, position, start row, end row) of a cycle table, checked.

    Bad positions and strokes, and blocks out of the order FS 1..9 then BS 9..1, raise
    :class:`InputError` (with the table's own ``reasons``, which are extended).
    """
    c, ln = tab.columns, tab.line
    pos, stroke = c["position"], c["stroke"]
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
    return seq


def _stroke_stats(st, seq, xs, devs, tab, masks, rel, rule, reasons):
    """:class:`BlockStats` of one stroke: position means (V), counts, noise; reasons added."""
    c, ln = tab.columns, tab.line
    over_all, oor_all, valid = masks
    t_all = c["time_s"]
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
            keep = _keep_within(dev, rule["k_mad"], rule["floor"])
            n_sp = x.size - int(np.count_nonzero(keep))
            if n_sp:
                excl.append(f"{n_sp} spikes")
                x, tt = x[keep], tt[keep]
            bs.n_spikes += n_sp
        where = f"{st} position {j} (lines {ln[s]}-{ln[e - 1]})"
        x = _settled(x, tt, excl, where, rule, bs, j, reasons,
                     lambda msg, line=ln[s]: reason(rel, line, msg))
        if x is None:
            continue
        m = x.mean()
        means[j - 1] = m
        n_used[j - 1] = x.size
        ss += float(np.sum((x - m) ** 2))
        nn += x.size - 1
        bs.block_dev_V[int(j)] = x - m
    bs.noise_V = np.sqrt(ss / nn) if nn > 0 else float("nan")
    return bs


def _settled(x, tt, excl, where, rule, bs, j, reasons, say):
    """The readings of a block to average (V), or None with its reason appended.

    Too few readings, or not settled under ``settle_action`` "reject" (or "trim" that
    leaves too few), reject the block; "trim" drops the unsettled start; an unsettled
    block is listed in ``bs.unsettled``.  ``say(message)``: the reason, naming the
    block's file and first line.
    """
    nmin, thr = rule["nmin"], rule["thr"]
    if x.size < nmin:
        why = f" after excluding {', '.join(excl)}" if excl else ""
        reasons.append(say(f"{where}: {x.size} valid readings{why}, at least {nmin} "
                           "required"))
        return None
    trend = block_trend(tt, x)
    if abs(trend) > thr:
        if rule["action"] == "reject":
            reasons.append(say(f"{where} has not settled: the reading drifts {trend:.3g} V "
                               f"across the block (limit {thr:g} V)"))
            return None
        if rule["action"] == "trim":
            k = settle(tt, x, thr, nmin)
            if k is None:
                reasons.append(say(f"{where} has not settled: the reading drifts "
                                   f"{trend:.3g} V across the block and trimming its start "
                                   f"leaves fewer than {nmin} settled readings"))
                return None
            bs.n_trimmed += k
            x = x[k:]
        bs.unsettled.append(int(j))
    return x


def read_records(items):
    """:func:`read_tables` of launch / ramp files [(bytes, rel)]: for ``parse_record(table=)``.

    Parameters
    ----------
    items : list of (bytes, str)
        Launch or ramp files' contents and names relative to the lot folder.

    Returns
    -------
    list
        One :class:`accelcal.ingest.csv_tables.Table` (or InputError) per item.
    """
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
    t0, t0_line = history.started_utc(raw, rel)
    return {"time_s": c["time_s"][keep], "voltage_V": v[keep], "temp_C": c["temp_C"][keep],
            "n_overload": int(over.sum()), "n_out_of_range": int(oor.sum()), "file": rel,
            "started_utc_s": t0, "started_utc_line": t0_line,
            "duration_s": float(c["time_s"][-1])}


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
