"""``python -m accelcal.compensate``: current and temperature -> acceleration (issue 24).

The navigation system's use of a certificate (docs/compensation.md): the
function :func:`compensate` (vectorised on numpy arrays) and the command line::

    python -m accelcal.compensate RESULTS_JSON POINTS_CSV [--current-resolution-mA R]
                                  [--extrapolate] [--hysteresis-u-g U]

POINTS_CSV has a header and the columns ``current_mA,temperature_C`` and
optionally ``a_p_g,a_o_g`` (0 when absent); the output (stdout) is the input
columns plus ``a_i_g,u_a_i_g`` (and ``flags`` with ``--extrapolate``).  The
model, its inversion and uncertainty are :mod:`accelcal.science.compensation`
(re-exported here).  Units: mA, degC, g = g_n = 9.80665 m/s^2.
"""
from __future__ import annotations

import argparse
import csv
import sys

import numpy as np

from accelcal.science.compensation import (  # noqa: F401  (the public names)
    A_LIMIT_G,
    CONSTANT_IN_T,
    FLAG_ACCELERATION,
    FLAG_TEMPERATURE,
    MODEL_TEXT,
    PARAMETERS,
    WRITTEN_SINCE,
    CompensationError,
    compensate,
    current,
    load,
)


# ------------------------------------------------------------------ command line
def read_points(path):
    """Rows of POINTS_CSV, checked; errors name the file and line.

    Parameters
    ----------
    path : str or path
        CSV with a header: ``current_mA,temperature_C[,a_p_g,a_o_g]``.

    Returns
    -------
    (header, rows, arrays) : list of str, list of (line, list of str), dict
        The header, each data row with its 1-based line, and {column: ndarray}.
    """
    with open(path, newline="") as f:
        rd = csv.reader(f)
        header = [h.strip() for h in next(rd, [])]
        need = ("current_mA", "temperature_C")
        miss = [c for c in need if c not in header]
        if miss:
            raise CompensationError(f"{path}, line 1: missing column(s) {', '.join(miss)} "
                                    f"(header current_mA,temperature_C[,a_p_g,a_o_g])")
        cols = [c for c in need + ("a_p_g", "a_o_g") if c in header]
        pos = [header.index(c) for c in cols]
        rows, vals = [], []
        for line, row in enumerate(rd, start=2):
            if not row:
                continue
            try:
                vals.append([float(row[p]) for p in pos])
            except (ValueError, IndexError):
                raise CompensationError(f"{path}, line {line}: not a number in "
                                        f"{', '.join(cols)}: {','.join(row)}") from None
            if not np.all(np.isfinite(vals[-1])):
                raise CompensationError(f"{path}, line {line}: a value is not finite")
            rows.append((line, row))
    V = np.array(vals, dtype=float).reshape(-1, len(cols))
    arr = {c: V[:, j] for j, c in enumerate(cols)}
    return header, rows, arr


def main(argv=None):
    """Command line (module docstring).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0, or 2 for a refused input (the message names file and line).
    """
    ap = argparse.ArgumentParser(prog="python -m accelcal.compensate",
                                 description="a_i (g) and u(a_i) from current and temperature")
    ap.add_argument("results_json")
    ap.add_argument("points_csv")
    ap.add_argument("--current-resolution-mA", type=float, default=0.0,
                    help="resolution of the current readings, mA (default 0)")
    ap.add_argument("--extrapolate", action="store_true",
                    help="compute points outside the tested range, flagged")
    ap.add_argument("--hysteresis-u-g", type=float, default=None,
                    help="u of the bias hysteresis in use, g (default: results.json's)")
    a = ap.parse_args(argv)
    try:
        header, rows, arr = read_points(a.points_csv)
        ai, u, codes = compensate(a.results_json, arr["current_mA"], arr["temperature_C"],
                                  arr.get("a_p_g", 0.0), arr.get("a_o_g", 0.0),
                                  a.current_resolution_mA, a.extrapolate, flags=True,
                                  hysteresis_u_g=a.hysteresis_u_g)
    except CompensationError as e:
        msg = str(e)
        if e.index is not None:
            msg = f"{a.points_csv}, line {rows[e.index][0]}: {msg}"
        print(f"error: {msg}", file=sys.stderr)
        return 2
    w = csv.writer(sys.stdout, lineterminator="\n")
    w.writerow(header + ["a_i_g", "u_a_i_g"] + (["flags"] if a.extrapolate else []))
    for (_, row), x, ux, c in zip(rows, ai.tolist(), u.tolist(), codes.tolist()):
        w.writerow(row + [repr(x), repr(ux)] + ([c] if a.extrapolate else []))
    return 0


if __name__ == "__main__":
    sys.exit(main())
