"""Which files a serial's archive folder must hold: runs, setpoint folders, launches, thermal.

The reasons name the folder or file (relative to the lot folder) and say what is
missing or not allowed; nothing is read here beyond the folder listings.
"""
from __future__ import annotations

import re

import numpy as np

from ..archive.safe_fs import refusal
from ..archive.safe_text import show
from .csv_tables import _LOOSE_SETPOINT, MAX_REASONS_PER_FILE, reason
from .stand_files import MAX_GRID_FACTOR, MAX_RECORD_SPAN_S, SERIAL_ENTRIES, SETPOINT_DIR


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
        :func:`accelcal.archive.safe_fs.list_dir` of the folder (hidden entries left out).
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
    from ..archive.safe_fs import list_dir, lstat_kind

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
