"""``<results>/<lot>/lot-compensation.csv``: a lot's compensation models in one file (issue 24).

One row per certified serial of lot.yaml (in its order), for a firmware
loader: every parameter of results.json ``compensation`` (value and model
term), the upper triangle of its covariance, the hysteresis in use and the
tested range.  The header is the same for every lot (all of
:data:`accelcal.science.compensation.PARAMETERS`); a parameter a serial does not have
(its mount not tested) is an empty cell.  Column names (docs/certificates.md,
"lot-compensation.csv"):

* ``serial``, ``certificate_id``, ``revision``;
* ``reference_temperature_C``, ``T_min_C``, ``T_max_C`` (tested range),
  ``acceleration_limit_g``, ``u_hysteresis_in_use_g``;
* per parameter p: ``p_<unit>`` (its value, the unit in the name as in
  lot-summary.csv: ``K1_mA_per_g``), then ``model_term_p_<unit>``;
* per pair p <= q (parameter order): ``cov_p_q`` in the product of the two
  units (``cov_k0_K1``: g * mA/g).

Values are written in full double precision (``repr``): the same numbers as
results.json to the last bit.
"""
from __future__ import annotations

import csv
import io

from ..science.compensation import PARAMETERS
from ..science.results_json import COEFF_UNITS

FILE_NAME = "lot-compensation.csv"


def unit_name(key):
    """``key`` with its unit, as lot-summary.csv names columns.

    Parameters
    ----------
    key : str
        A coefficient key.

    Returns
    -------
    str
        e.g. ``betaT1_ppm_per_degC``.
    """
    return f"{key}_{COEFF_UNITS[key].replace('/', '_per_').replace('^', '')}"


def header():
    """The column names (every lot the same).

    Returns
    -------
    list of str
    """
    P = PARAMETERS
    return (["serial", "certificate_id", "revision", "reference_temperature_C", "T_min_C",
             "T_max_C", "acceleration_limit_g", "u_hysteresis_in_use_g"]
            + [c for p in P for c in (unit_name(p), f"model_term_{unit_name(p)}")]
            + [f"cov_{P[i]}_{P[j]}" for i in range(len(P)) for j in range(i, len(P))])


def status_block(comp):
    """What a serial's status carries for this file.

    Parameters
    ----------
    comp : dict or None
        results.json ``compensation``.

    Returns
    -------
    dict or None
        The block's numbers without its texts, ``u_hysteresis_in_use_g`` flat.
    """
    if not comp:
        return None
    keep = ("reference_temperature_C", "temperature_range_C", "acceleration_limit_g",
            "parameters", "values", "covariance", "model_term")
    return {**{k: comp[k] for k in keep},
            "u_hysteresis_in_use_g": comp["hysteresis_in_use"]["u_g"]}


def row(st):
    """One CSV row of a certified serial.

    Parameters
    ----------
    st : dict
        The serial's status (``compensation``: :func:`status_block`).

    Returns
    -------
    list of str
        In :func:`header` order; empty cells for absent parameters.
    """
    c = st["compensation"]
    idx = {p: i for i, p in enumerate(c["parameters"])}

    def num(x):
        return "" if x is None else repr(x)

    vals = []
    for p in PARAMETERS:
        i = idx.get(p)
        vals += ["", ""] if i is None else [num(c["values"][i]), num(c["model_term"][i])]
    cov = []
    for a in range(len(PARAMETERS)):
        for b in range(a, len(PARAMETERS)):
            i, j = idx.get(PARAMETERS[a]), idx.get(PARAMETERS[b])
            cov.append("" if i is None or j is None else num(c["covariance"][i][j]))
    return ([st["serial"], st.get("certificate_id", ""), st.get("revision", ""),
             num(c["reference_temperature_C"]), num(c["temperature_range_C"][0]),
             num(c["temperature_range_C"][1]), num(c["acceleration_limit_g"]),
             num(c["u_hysteresis_in_use_g"])] + vals + cov)


def csv_bytes(rows):
    """lot-compensation.csv of a lot.

    Parameters
    ----------
    rows : list of dict
        The serials' statuses in lot.yaml order (only certified ones are written).

    Returns
    -------
    bytes
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header())
    for st in rows:
        if st.get("status") == "accepted" and st.get("compensation"):
            w.writerow(row(st))
    return buf.getvalue().encode()
