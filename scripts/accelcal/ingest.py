"""Reading and validating the stand's CSV files (archive format v1).

Every problem is reported as a :class:`Reason` naming the file (relative to the
lot folder) and the 1-based line, so a line operator can open the file and
look.  Nothing here writes anywhere.

Parsing uses pandas' C reader on the whole file; only the lines it flags are
looked at individually.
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
    """A rejection reason as written to rejected.json."""
    return {"file": file, "line": None if line is None else int(line), "message": message}


class InputError(Exception):
    """Raised with one or more :func:`reason` dicts."""

    def __init__(self, reasons):
        self.reasons = list(reasons)
        super().__init__("; ".join(r["message"] for r in self.reasons))


@dataclass
class Table:
    """A parsed CSV: numeric columns plus the 1-based file line of every row."""

    file: str
    columns: dict
    line: np.ndarray
    n_comment_lines: int
    sha256: str = ""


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

    Raises
    ------
    InputError
        For a wrong header, wrong field count, non-numeric/NaN values, a file
        not ending in a newline (cut short), or an empty body.
    """
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError([reason(rel, None, f"file is not UTF-8 text ({e.reason})")])
    lines = text.split("\n")
    n_comment = 0
    while n_comment < len(lines) and lines[n_comment].startswith("#"):
        n_comment += 1
    if n_comment >= len(lines) or not lines[n_comment].strip():
        raise InputError([reason(rel, n_comment + 1, "missing header line "
                                 f"'{','.join(columns)}'")])
    header = [h.strip() for h in lines[n_comment].rstrip("\r").split(",")]
    if header != list(columns):
        raise InputError([reason(rel, n_comment + 1, f"header is '{','.join(header)}', "
                                 f"expected '{','.join(columns)}'")])
    first = n_comment + 2  # file line of the first data row
    body_lines = lines[n_comment + 1:]
    if body_lines and body_lines[-1] == "":
        body_lines = body_lines[:-1]
    elif body_lines:
        raise InputError([reason(rel, first + len(body_lines) - 1,
                                 "last line has no line end (file cut short?)")])
    if not body_lines:
        raise InputError([reason(rel, first, "no data rows")])
    ncol = len(columns)
    # field count, vectorised: commas per line
    commas = np.char.count(np.array(body_lines, dtype=str), ",")
    bad = np.flatnonzero(commas != ncol - 1)
    reasons = []
    for i in bad[:MAX_REASONS_PER_FILE]:
        nf = int(commas[i]) + 1 if body_lines[i].strip() else 0
        hint = " (file cut short?)" if i == len(body_lines) - 1 and nf < ncol else ""
        reasons.append(reason(rel, first + i, f"row has {nf} fields, expected {ncol}{hint}"))
    if reasons:
        raise InputError(reasons)
    df = pd.read_csv(io.StringIO("\n".join(body_lines)), header=None, names=list(columns),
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
        for i in badv[:MAX_REASONS_PER_FILE - len(reasons)]:
            reasons.append(reason(rel, line_no[i], f"{c} value '{col.iloc[i]}' is not a "
                                  "finite number"))
        out[c] = vals
    if reasons:
        raise InputError(reasons)
    t = out["time_s"]
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    for i in back[:MAX_REASONS_PER_FILE]:
        same_row = all(
            (out[c][i] == out[c][i + 1]) for c in columns
        )
        what = "duplicated row" if same_row else (
            "time repeats" if dt[i] == 0 else "time goes backwards")
        reasons.append(reason(rel, line_no[i + 1], f"{what}: time_s {t[i + 1]:g} after "
                              f"{t[i]:g} on line {line_no[i]}"))
    if reasons:
        raise InputError(reasons)
    return Table(rel, out, line_no, n_comment)


@dataclass
class BlockStats:
    """Per-position statistics of one stroke."""

    mean_V: np.ndarray              # (9,) position means, V (NaN where rejected)
    n_used: np.ndarray              # (9,) readings used
    n_overload: int = 0
    n_out_of_range: int = 0
    n_spikes: int = 0
    unsettled: list = field(default_factory=list)   # positions flagged
    noise_V: float = float("nan")   # pooled within-block std, V


@dataclass
class CycleData:
    """A validated tumble cycle file: FS and BS statistics."""

    file: str
    strokes: dict                   # {"FS": BlockStats, "BS": BlockStats}
    temp_mean_C: float
    temp_min_C: float
    temp_max_C: float


def robust_keep(x, k_mad, floor):
    """Mask of readings within k_mad robust sigmas (1.4826*MAD, floored) of the median."""
    med = np.median(x)
    mad = 1.4826 * np.median(np.abs(x - med))
    return np.abs(x - med) <= k_mad * max(mad, floor)


def parse_cycle(raw, rel, cfg, range_V):
    """Validate one tumble cycle file and compute its position means.

    Parameters
    ----------
    raw : bytes
    rel : str
        File path relative to the lot folder.
    cfg : dict
        ``ingest`` section of the config (min_readings, spike_k_mad,
        settle_threshold_V, settle_action, resolution_V).
    range_V : float
        Voltmeter range; readings beyond it are out of range.

    Returns
    -------
    CycleData

    Raises
    ------
    InputError
    """
    tab = read_table(raw, rel, CYCLE_COLUMNS, text_columns=("stroke",))
    c = tab.columns
    pos, stroke, v, ln = c["position"], c["stroke"], c["voltage_V"], tab.line
    reasons = []
    badpos = np.flatnonzero((pos != np.round(pos)) | (pos < 1) | (pos > 9))
    for i in badpos[:MAX_REASONS_PER_FILE]:
        reasons.append(reason(rel, ln[i], f"position {pos[i]:g} is not an integer 1..9"))
    badst = np.flatnonzero(~np.isin(stroke, ("FS", "BS")))
    for i in badst[:MAX_REASONS_PER_FILE]:
        reasons.append(reason(rel, ln[i], f"stroke '{stroke[i]}' is not FS or BS"))
    if reasons:
        raise InputError(reasons)
    pos = pos.astype(int)
    # blocks = runs of equal (stroke, position)
    key = np.char.add(stroke.astype(str), pos.astype(str))
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    seq = [(stroke[s], pos[s], s, e) for s, e in zip(starts, ends)]
    expected = [("FS", j) for j in range(1, 10)] + [("BS", j) for j in range(9, 0, -1)]
    got = [(a, b) for a, b, _, _ in seq]
    if got != expected:
        # name the first departure from the expected order
        for k, exp in enumerate(expected):
            if k >= len(got):
                last = ln[-1]
                missing = ", ".join(f"{s} position {j}" for s, j in expected[k:])
                raise InputError([reason(rel, last, f"file ends after line {last}: missing "
                                         f"{missing} (file cut short?)")])
            if got[k] != exp:
                s0 = seq[k][2]
                seen_before = got[k] in got[:k]
                why = "repeats a block already recorded" if seen_before else "is out of order"
                raise InputError([reason(rel, ln[s0], f"block {got[k][0]} position "
                                         f"{got[k][1]} {why}; expected {exp[0]} position "
                                         f"{exp[1]}")])
        raise InputError([reason(rel, ln[seq[len(expected)][2]], "extra blocks after the "
                                 "back stroke (expected FS 1..9 then BS 9..1)")])
    strokes = {}
    res_floor = cfg.get("resolution_V", 1e-8)
    for st in ("FS", "BS"):
        means = np.full(9, np.nan)
        n_used = np.zeros(9, int)
        bs = BlockStats(means, n_used)
        ss, nn = 0.0, 0
        for a, j, s, e in seq:
            if a != st:
                continue
            x = v[s:e]
            over = x >= 0.99 * OVERLOAD_V
            oor = (~over) & (np.abs(x) > range_V)
            bs.n_overload += int(over.sum())
            bs.n_out_of_range += int(oor.sum())
            x = x[~(over | oor)]
            tt = c["time_s"][s:e][~(over | oor)]
            if x.size >= 3:
                keep = robust_keep(x, cfg.get("spike_k_mad", 6.0), res_floor)
                bs.n_spikes += int((~keep).sum())
                x, tt = x[keep], tt[keep]
            if x.size < cfg["min_readings"]:
                reasons.append(reason(rel, ln[s], f"{st} position {j}: {x.size} valid readings "
                                      f"(lines {ln[s]}-{ln[e - 1]}), at least "
                                      f"{cfg['min_readings']} required"))
                continue
            # settling: linear trend across the block
            if x.size >= 3 and np.ptp(tt) > 0:
                slope = np.polyfit(tt - tt.mean(), x, 1)[0]
                if abs(slope * np.ptp(tt)) > cfg.get("settle_threshold_V", np.inf):
                    if cfg.get("settle_action", "flag") == "reject":
                        reasons.append(reason(rel, ln[s], f"{st} position {j} has not settled: "
                                              f"trend {slope * np.ptp(tt):.3g} V across the "
                                              "block"))
                        continue
                    bs.unsettled.append(int(j))
            means[j - 1] = x.mean()
            n_used[j - 1] = x.size
            ss += float(np.sum((x - x.mean()) ** 2))
            nn += x.size - 1
        bs.noise_V = np.sqrt(ss / nn) if nn > 0 else float("nan")
        strokes[st] = bs
    if reasons:
        raise InputError(reasons)
    T = c["temp_C"]
    return CycleData(rel, strokes, float(T.mean()), float(T.min()), float(T.max()))


def parse_record(raw, rel, range_V):
    """Validate a stability launch or thermal ramp (``time_s,voltage_V,temp_C``).

    Overload codes and out-of-range readings are dropped and counted.

    Returns
    -------
    dict with ``time_s``, ``voltage_V``, ``temp_C`` (arrays), ``n_overload``,
    ``n_out_of_range``.
    """
    tab = read_table(raw, rel, RECORD_COLUMNS)
    c = tab.columns
    v = c["voltage_V"]
    over = v >= 0.99 * OVERLOAD_V
    oor = (~over) & (np.abs(v) > range_V)
    keep = ~(over | oor)
    if keep.sum() < 10:
        raise InputError([reason(rel, None, f"only {int(keep.sum())} valid readings")])
    return {"time_s": c["time_s"][keep], "voltage_V": v[keep], "temp_C": c["temp_C"][keep],
            "n_overload": int(over.sum()), "n_out_of_range": int(oor.sum()), "file": rel}


SETPOINT_DIR = re.compile(r"^T([+-]\d+)$")
CYCLE_FILE = re.compile(r"^cycle([1-9]\d*)\.csv$")
LAUNCH_FILE = re.compile(r"^launch([1-9]\d*)\.csv$")
