"""Thermal history of a serial: when each run started, their order, each run's branch.

Archive format, "Thermal history and stated calibrations": a tumble cycle file, a
launch file and ``ramp.csv`` may open with the comment line
``# started_utc: 2026-12-01T08:12:30Z``.  :func:`started_utc` reads it from a
file's comment block (a line that does not parse is rejected with its line);
:func:`order` puts the runs of a serial in time order (runs whose times overlap
are rejected, naming the later file and its line) and, when every tumble run has
a start time, gives each tumble run its branch of the temperature hysteresis:

* a setpoint approached from below (the previous run's setpoint was lower) is on
  the **heating** branch, from above on the **cooling** branch;
* a run at the same setpoint as the previous one stays on that one's branch;
* runs at the reference temperature before the chamber first leaves it are on
  **neither** branch (the item as stored: the centre of the loop, what the values
  at T0 refer to).

Stability launches (at T0) and the thermal ramp take part in the order when they
carry a start time; the ramp leaves the item on the branch of its last leg, at its
last temperature.  Without a start time they are not placed (the archive format
makes the order known from the tumble runs alone).

:func:`branch_offset_sign` gives the sign of a run's bias offset from the loop's
centre in units of hT/2 (heating -1, cooling +1 for a loop whose cooling branch
lies above the heating one), which :func:`accelcal.science.hysteresis_steps.correct_runs`
removes.
"""
from __future__ import annotations

import datetime as _dt
import re

from .csv_tables import InputError, reason

#: The value of a started_utc line: ISO 8601 date and time in UTC (Z or +00:00).
_STAMP = re.compile(r"\A(\d{4}-\d{2}-\d{2})T(\d{2}:\d{2}:\d{2}(?:\.\d{1,9})?)(Z|\+00:00)\Z",
                    re.ASCII)
#: A comment line that means to state a start time (what follows must then parse).
_KEY = re.compile(rb"\A#\s*started_utc\b", re.IGNORECASE)

#: Most comment lines scanned for a start time (the header block of a stand file is short).
MAX_COMMENT_LINES = 200

BRANCHES = ("heating", "cooling", "neither")


def parse_stamp(text):
    """Seconds since 1970-01-01T00:00:00Z of a started_utc value, or None if it does not parse.

    Parameters
    ----------
    text : str
        E.g. ``2026-12-01T08:12:30Z``; fractions of a second allowed; the zone
        must be UTC (``Z`` or ``+00:00``).

    Returns
    -------
    float or None
        POSIX time, s.
    """
    m = _STAMP.match(text)
    if not m:
        return None
    frac = ""
    clock = m.group(2)
    if "." in clock:
        clock, frac = clock.split(".")
    try:
        t = _dt.datetime.fromisoformat(f"{m.group(1)}T{clock}+00:00")
    except ValueError:           # 2026-13-01, 25:00:00 ...
        return None
    return t.timestamp() + (float("0." + frac) if frac else 0.0)


def format_stamp(t_s):
    """ISO 8601 UTC text (``2026-12-01T08:12:30Z``) of a POSIX time in s (whole seconds).

    Parameters
    ----------
    t_s : float
        POSIX time, s (rounded to the nearest whole second).

    Returns
    -------
    str
        The time in UTC, ``YYYY-MM-DDTHH:MM:SSZ``.
    """
    return _dt.datetime.fromtimestamp(round(t_s), _dt.timezone.utc).strftime(
        "%Y-%m-%dT%H:%M:%SZ")


def started_utc(raw, rel):
    """The start time stated in a file's comment block.

    Parameters
    ----------
    raw : bytes
        The file.
    rel : str
        Its path relative to the lot folder (for the reason).

    Returns
    -------
    (t_s, line) : (float, int) or (None, None)
        POSIX time (s) and the 1-based line of the ``started_utc`` comment; None
        when the file states none.

    Raises
    ------
    InputError
        A started_utc line that does not parse, or two of them (file and line named).
    """
    found = None
    pos = 3 if raw.startswith(b"\xef\xbb\xbf") else 0
    for line_no in range(1, MAX_COMMENT_LINES + 1):
        if not raw.startswith(b"#", pos):
            break
        end = raw.find(b"\n", pos)
        end = len(raw) if end < 0 else end
        line = raw[pos:end].rstrip(b"\r")
        pos = end + 1
        if not _KEY.match(line):
            continue
        text = line.decode("utf-8", "replace")
        m = re.match(r"\A#\s*started_utc:\s*(\S+)\s*\Z", text)
        t = parse_stamp(m.group(1)) if m else None
        if t is None:
            raise InputError([reason(rel, line_no, f"started_utc does not parse: "
                                     f"'{text[:80]}' (expected '# started_utc: "
                                     "2026-12-01T08:12:30Z', ISO 8601 in UTC)")])
        if found is not None:
            raise InputError([reason(rel, line_no, f"a second started_utc line (the first "
                                     f"is line {found[1]}): which one is right is unknown")])
        found = (t, line_no)
    return found if found is not None else (None, None)


def _event_sort_key(ev):
    return (ev["start_s"], ev["file"])


def order(tumble, launches, ramp, T0_C):
    """Runs of one serial in time order, overlaps, and each tumble run's branch.

    Parameters
    ----------
    tumble : sequence of ((mount, setpoint_C), cycles)
        Each run's parsed cycle files (:class:`accelcal.ingest.stand_files.CycleData`, with
        ``started_utc_s``, ``started_utc_line``, ``duration_s``).
    launches : sequence of dict
        Parsed launch files (:func:`accelcal.ingest.stand_files.parse_record` dicts).
    ramp : dict or None
        Parsed ramp.csv; ``ramp_end`` of it: (last temperature degC, direction of
        its last leg, +1 heating / -1 cooling) when known.
    T0_C : float
        Reference temperature, degC.

    Returns
    -------
    (history, reasons)
        ``history``: ``known`` (every tumble run has a start time), ``branches``
        {(mount, setpoint): 'heating' | 'cooling' | 'neither'} (empty when not
        known), ``sequence`` (the placed runs in time order: {kind, key, file,
        start_utc, branch}); ``reasons``: overlapping runs (file and line of the
        later one's started_utc).
    """
    events, unstamped = [], 0
    for key, cycles in tumble:
        stamped = [c for c in cycles if c.started_utc_s is not None]
        if not stamped:
            unstamped += 1
            continue
        first = min(stamped, key=lambda c: c.started_utc_s)
        events.append({"kind": "tumble", "key": key, "setpoint_C": float(key[1]),
                       "file": first.file, "line": first.started_utc_line,
                       "start_s": first.started_utc_s,
                       "end_s": max(c.started_utc_s + c.duration_s for c in stamped),
                       "end_file": max(stamped, key=lambda c: c.started_utc_s
                                       + c.duration_s).file,
                       "parts": [(c.started_utc_s, c.started_utc_s + c.duration_s, c.file,
                                  c.started_utc_line) for c in stamped]})
    for rec, kind in [(L, "launch") for L in launches] + ([(ramp, "ramp")] if ramp else []):
        if rec.get("started_utc_s") is None:
            continue
        t = rec["started_utc_s"]
        events.append({"kind": kind, "key": None, "setpoint_C": float(T0_C),
                       "file": rec["file"], "line": rec["started_utc_line"], "start_s": t,
                       "end_s": t + rec["duration_s"], "end_file": rec["file"],
                       "parts": [(t, t + rec["duration_s"], rec["file"],
                                  rec["started_utc_line"])],
                       "end_state": rec.get("ramp_end")})
    reasons = _overlaps(events)
    events.sort(key=_event_sort_key)
    known = unstamped == 0 and bool(tumble) and not reasons
    branches, seq = {}, []
    state, prev_T = "neither", float(T0_C)
    for ev in events:
        T = ev["setpoint_C"]
        # a move of more than half a degree sets the branch; a run at the same
        # setpoint stays on the branch of the one before
        if T > prev_T + 0.5:
            state = "heating"
        elif T < prev_T - 0.5:
            state = "cooling"
        prev_T = T
        if ev["kind"] == "tumble":
            branches[ev["key"]] = state
        seq.append({"kind": ev["kind"], "key": ev["key"], "file": ev["file"],
                    "start_utc": format_stamp(ev["start_s"]),
                    "branch": state if ev["kind"] == "tumble" else None})
        if ev["kind"] == "ramp" and ev.get("end_state"):
            T_end, direction = ev["end_state"]
            prev_T = float(T_end)
            state = "heating" if direction > 0 else "cooling"
    return {"known": known, "branches": branches if known else {},
            "sequence": seq, "n_unstamped_runs": unstamped}, reasons


def _overlaps(events):
    """Reasons for runs (and cycle files within a run) whose times overlap."""
    reasons = []
    for ev in events:            # the cycle files of one run one after the other
        parts = sorted(ev["parts"])
        for (_, e0, f0, _), (s1, _, f1, ln1) in zip(parts, parts[1:]):
            if s1 < e0:
                reasons.append(reason(f1, ln1, f"started_utc {format_stamp(s1)} is before "
                                      f"the end of {f0} ({format_stamp(e0)}, its start + "
                                      "last time_s): the files' times overlap"))
    ordered = sorted(events, key=_event_sort_key)
    for a, b in zip(ordered, ordered[1:]):
        if b["start_s"] < a["end_s"]:
            reasons.append(reason(b["file"], b["line"], f"run starts at "
                                  f"{format_stamp(b['start_s'])}, before the end of the run of "
                                  f"{a['end_file']} ({format_stamp(a['end_s'])}, its start + last "
                                  "time_s): the runs' times overlap"))
    return reasons


def branch_offset_sign(branch):
    """Sign of a run's bias offset from the loop's centre, in units of (b_cool - b_heat)/2.

    ``heating`` -1, ``cooling`` +1, ``neither`` 0; None (unknown) stays None.

    Parameters
    ----------
    branch : str or None
        The run's branch: ``'heating'``, ``'cooling'``, ``'neither'`` or None (unknown).

    Returns
    -------
    float or None
        -1.0, +1.0 or 0.0 (dimensionless, in units of (b_cool - b_heat)/2); None for
        an unknown branch (or any other text).
    """
    return {"heating": -1.0, "cooling": 1.0, "neither": 0.0}.get(branch)
