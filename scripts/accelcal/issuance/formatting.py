"""Numbers as the certificate and the lot summary print them.

One rounding rule for every printed number (:func:`round_sig`): the number's
decimal representation (``repr``, the digits results.json states) rounded
half-up (GUM 7.2.6) to n significant digits, a carry keeping n digits (0.0996
-> 0.10 at two digits, 9.996 -> 10.0 at three).  The formats built on it:

* :func:`round_to_U` -- a value and its expanded uncertainty U: U to two
  significant digits, the value to the same decimal place (the coefficient
  tables, the conformity rows, the headline);
* :func:`fmt_sig` -- n significant digits in ``%g`` form (the templates'
  ``sig`` filter: coverage factors, guard factor, the lot summary's values);
* :func:`fmt_u` -- a standard uncertainty of the budget table.

:func:`budget_tables` builds the certificate's uncertainty-budget tables from
the result of :func:`accelcal.uncertainty.evaluation.evaluate` (the numbers stay in
results.json at full precision; only the certificate rounds).
"""
from __future__ import annotations

import math
from decimal import ROUND_HALF_UP, Decimal

#: Main coefficients of the certificate's budget table: (key, symbol, display unit, scale).
#: ``scale`` multiplies u in the coefficient's unit; "rel" means relative to the value, ppm.
#: One table (the coefficients at T0) keeps the certificate at about one reference render
#: (issue 7); every coefficient's budget is in results.json ``uncertainty_budget``.
BUDGET_TABLES = (
    ("Values at the reference temperature",
     (("K1", "K1", "ppm of K1", "rel"), ("k0", "k0", "µg", 1e6), ("k2", "k2", "µg/g²", 1e6),
      ("k3", "k3", "µg/g³", 1e6), ("deltaO", "δO", "µrad", 1e6),
      ("deltaP", "δP", "µrad", 1e6))),
)


# --------------------------------------------------------------------------------------
# the rounding rule
# --------------------------------------------------------------------------------------

def round_at(x, exponent):
    """``x`` rounded half-up at the decimal place 10**exponent, as a Decimal.

    The decimal representation of ``x`` (``repr``: the shortest that reads
    back as the same float, the digits results.json states) is rounded, not
    its binary value: 0.125 -> 0.13 at exponent -2 (``f"{0.125:.2f}"`` gives
    0.12, the binary value's round-half-even).  ``x`` finite.
    """
    return Decimal(repr(float(x))).quantize(Decimal(1).scaleb(exponent), rounding=ROUND_HALF_UP)


def round_sig(x, digits, coarsest=None):
    """``x`` rounded half-up to ``digits`` significant digits (GUM 7.2.6).

    Parameters
    ----------
    x : float
        Finite, non-zero number (any unit).
    digits : int
        Significant digits kept (>= 1).  A carry keeps that many: 0.0996 ->
        0.10 and 9.96 -> 10 at two digits (not 0.100, 10.0).
    coarsest : int, optional
        Never round at a coarser place than 10**coarsest (the budget table
        keeps every integer digit: ``coarsest=0`` prints 131, not 130).

    Returns
    -------
    (rounded, exponent) : Decimal, int
        The rounded number and the exponent of its last kept digit (the
        place a value printed beside it is rounded to).
    """
    d = Decimal(repr(float(x)))
    e = d.adjusted() - (digits - 1)              # exponent of the last significant digit
    if coarsest is not None:
        e = min(e, coarsest)
    r = round_at(x, e)
    if r.adjusted() > d.adjusted() and (coarsest is None or e + 1 <= coarsest):
        e += 1                                   # 9.96 -> 10: still `digits` digits
        r = round_at(x, e)
    return r, e


# --------------------------------------------------------------------------------------
# formats
# --------------------------------------------------------------------------------------

def fmt_sig(v, digits=6):
    """``v`` to ``digits`` significant digits in ``%g`` form ('–' for None).

    The templates' ``sig`` filter.  ``%g`` form: trailing zeros dropped,
    exponent form below 1e-4 and from 10**digits (``1.5e-05``, ``1.23457e+06``).
    """
    if v is None:
        return "–"
    if v == 0 or not math.isfinite(v):
        return f"{v:.{digits}g}"
    # the rounded number has at most `digits` digits: %g prints exactly them
    return f"{float(round_sig(v, digits)[0]):.{digits}g}"


def round_to_U(value, U):
    """(value, U) as strings: U to two significant digits, value to match (GUM 7.2.6).

    U is rounded half-up to two significant digits (a carry such as 0.0996 ->
    0.10 keeps two digits); the value is rounded to the same decimal place.
    Very small or large numbers share one exponent, the larger of value and U
    (e.g. ``("9.14e-5", "0.12e-5")``).  A list value (a range, e.g. the
    programme's temperature span) is printed as ``lo … hi`` (six significant
    digits each); a value without U (None, zero or not finite) to seven.
    """
    if isinstance(value, (list, tuple)):
        return " … ".join(fmt_sig(x, 6) for x in value), "–"
    if value is None:
        return "–", "–"
    if U is None or U <= 0 or not math.isfinite(U):
        return fmt_sig(value, 7), "–"
    Ur, e = round_sig(U, 2)
    vr = round_at(value, e)
    dec = max(0, -e)
    if dec > 12 or abs(value) >= 1e5 or (value != 0 and abs(value) < 1e-4):
        # scientific form sharing the exponent of the larger of value and U
        ex = max(Ur.adjusted(), vr.adjusted() if vr != 0 else Ur.adjusted())
        d = max(0, ex - e)
        sc = Decimal(1).scaleb(-ex)
        return f"{vr * sc:.{d}f}e{ex}", f"{Ur * sc:.{d}f}e{ex}"
    return f"{vr:.{dec}f}", f"{Ur:.{dec}f}"


def fmt_u(x):
    """A standard uncertainty of the budget table: two significant digits, every
    integer digit kept (131, not 130: the tables as issued), '–' for None."""
    if x is None or not math.isfinite(x):
        return "–"
    if x == 0:
        return "0"
    r, e = round_sig(x, 2, coarsest=0)
    return f"{r:.{max(0, -e)}f}"


# --------------------------------------------------------------------------------------
# the certificate's uncertainty-budget tables
# --------------------------------------------------------------------------------------

def budget_tables(ub, coeffs):
    """Uncertainty-budget tables for the certificate (standard uncertainties per source).

    Parameters
    ----------
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result (``budget``, ``u``,
        ``u_gum``, ``coefficients``), u in the coefficient's unit; each
        budget entry names its source by ``key`` and ``source`` (the label).
    coeffs : dict
        results.json ``coefficients`` (the values, for the relative column).

    Returns
    -------
    list of dict
        ``title``, ``columns`` [{key, symbol, unit}], ``rows`` [{source,
        cells}] (u of each source, two significant digits, in the column's
        display unit), ``uc`` (combined, Monte Carlo), ``ugum`` (combined,
        first-order GUM), ``U``, ``ks`` (k of each column) and ``k`` (the
        common k, None when the columns differ).
    """
    tables = []
    for title, cols in BUDGET_TABLES:
        present = [c for c in cols if c[0] in ub["budget"] and c[0] in ub["u_gum"]]
        if not present:
            continue

        def conv(key, scale, x):
            if x is None:
                return None
            if scale == "rel":
                return x / abs(coeffs[key]["value"]) * 1e6
            return x * scale

        srcs = {}                  # source key -> its label (budget_sources.SOURCES)
        for c in present:
            for b in ub["budget"][c[0]]:
                srcs.setdefault(b["key"], b["source"])
        rows = []
        for sk, label in srcs.items():
            cells = []
            for key, _, _, scale in present:
                b = {x["key"]: x for x in ub["budget"][key]}.get(sk)
                if b is None:
                    cells.append("–")
                elif b["u"] <= 1e-6 * ub["u"][key]:
                    cells.append("0")  # cancels in the model (e.g. a gain in a ratio)
                else:
                    cells.append(fmt_u(conv(key, scale, b["u"])))
            rows.append({"source": label, "cells": cells})
        tables.append({
            "title": title,
            "columns": [{"key": c[0], "symbol": c[1], "unit": c[2]} for c in present],
            "rows": rows,
            "uc": [fmt_u(conv(c[0], c[3], ub["u"][c[0]])) for c in present],
            "ugum": [fmt_u(conv(c[0], c[3], ub["u_gum"][c[0]])) for c in present],
            "U": [fmt_u(conv(c[0], c[3], ub["coefficients"][c[0]]["U"])) for c in present],
            # one k per column (issue 11: from each coefficient's distribution); "k" is the
            # common value when every column shares it, else None
            "ks": [ub["coefficients"][c[0]]["k"] for c in present],
            "k": (ub["coefficients"][present[0][0]]["k"]
                  if len({ub["coefficients"][c[0]]["k"] for c in present}) == 1 else None),
        })
    return tables


def with_budget_tables(ub, coeffs):
    """The budget of :func:`accelcal.uncertainty.evaluation.evaluate` with its certificate tables
    (``tables``, :func:`budget_tables`) added: what the template reads as ``budget``."""
    if not ub:
        return ub
    return {**ub, "tables": budget_tables(ub, coeffs)}
