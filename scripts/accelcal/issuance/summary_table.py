"""The serials table of a lot summary: rows rounded as on the certificate, sort keys, filters.

The lot-summary page (``templates/lot-summary.html.j2``) shows one row per serial of
lot.yaml.  Each coefficient is printed as the certificate prints it (the value rounded
to the digits of its expanded uncertainty U, U to two significant digits:
:func:`accelcal.issuance.formatting.round_to_U`, through
:func:`accelcal.issuance.report.table_rows`),
and carries the unrounded value as its sort key.  The page's own script sorts the
columns and filters the rows by verdict and flag code; without script the table is
complete and in lot.yaml order.
"""
from __future__ import annotations

from ..science import results_json
from .report import table_rows

#: Order of the verdict filter's choices (a rejected serial has no verdict: "rejected").
VERDICT_ORDER = ("pass", "fail", "inconclusive", "partial", "rejected")
NO_FLAG = "(none)"


def value_cell(key, value, unc):
    """One coefficient cell of the serials table.

    Parameters
    ----------
    key : str
        Coefficient name of results.json (``K1``, ``k0``, ...); its unit is
        :data:`accelcal.science.results_json.COEFF_UNITS` ``[key]``.
    value : float or None
        The coefficient's value, in that unit.
    unc : dict or None
        ``{"U", "k", "coverage_interval"}`` of the coefficient (a serial's status
        ``key_uncertainty`` entry), in the same unit; None when unknown.

    Returns
    -------
    dict
        ``text`` (``"1.30012 ± 0.00026"``; a chi-square interval as
        ``"8.1e-6 [5.2e-6 … 1.3e-5]"``; the value alone, seven significant digits,
        without U), ``sort`` (the unrounded value as ``repr``, ``""`` for none) and
        ``title`` (the coverage factor, ``"k = 2"``, or ``""``).
    """
    if value is None:
        return {"text": "", "sort": "", "title": ""}
    unc = unc or {}
    entry = {"value": value, "U": unc.get("U"), "k": unc.get("k"),
             "coverage_interval": unc.get("coverage_interval"),
             "unit": results_json.COEFF_UNITS.get(key, "")}
    (row,) = table_rows({key: entry}, [(key, "")])
    if row["interval"]:
        text = f"{row['value']} {row['U']}"
    elif row["U"] == "–":
        text = row["value"]
    else:
        text = f"{row['value']} ± {row['U']}"
    return {"text": text, "sort": repr(float(value)),
            "title": f"k = {row['k']}" if row["k"] else ""}


def table_row(status, keys):
    """A serial's row of the table from its status (``runner``'s per-serial dict).

    Parameters
    ----------
    status : dict
        ``serial``, ``status`` ("accepted" / "rejected") and, when accepted,
        ``certificate_id``, ``verdict``, ``flags`` (codes), ``key`` (values in the
        units of :data:`accelcal.science.results_json.COEFF_UNITS`) and ``key_uncertainty``.
    keys : sequence of str
        The coefficient columns, in order.

    Returns
    -------
    dict
        ``serial``, ``status``, ``certificate_id``, ``verdict``, ``flags`` (each code
        once, in order), ``filter_verdict`` (the verdict, or "rejected") and
        ``cells`` (:func:`value_cell` of each key).
    """
    vals = status.get("key") or {}
    unc = status.get("key_uncertainty") or {}
    verdict = status.get("verdict") or ""
    return {"serial": status["serial"], "status": status["status"],
            "certificate_id": status.get("certificate_id") or "", "verdict": verdict,
            "flags": list(dict.fromkeys(status.get("flags") or [])),
            "filter_verdict": "rejected" if status["status"] == "rejected" else verdict,
            "cells": [value_cell(k, vals.get(k), unc.get(k)) for k in keys]}


def filter_choices(rows):
    """Choices of the verdict and flag filters: what occurs in the lot.

    Parameters
    ----------
    rows : list of dict
        :func:`table_row` rows.

    Returns
    -------
    dict
        ``verdicts``: [(verdict, count)] in :data:`VERDICT_ORDER` (others after);
        ``flags``: [(code, count)] sorted by code, then ``(none)`` with the number of
        rows without a flag.
    """
    verdicts, flags = {}, {}
    for r in rows:
        verdicts[r["filter_verdict"]] = verdicts.get(r["filter_verdict"], 0) + 1
        for code in r["flags"]:
            flags[code] = flags.get(code, 0) + 1
    order = {v: i for i, v in enumerate(VERDICT_ORDER)}
    vs = sorted(verdicts.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0]))
    fl = sorted(flags.items())
    fl.append((NO_FLAG, sum(1 for r in rows if not r["flags"])))
    return {"verdicts": vs, "flags": fl}
