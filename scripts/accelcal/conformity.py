"""Conformity decisions against the product limits (ILAC-G8 guarded acceptance).

The limits live in ``config/config.yaml`` (``limits``), the rule in
``decision_rule``.  Each limit item names a coefficient key of results.json
(``characteristic``) and gives ``max`` and/or ``min`` in the coefficient's
unit; ``abs: true`` applies the limit to the absolute value.  The special
characteristic ``operating_range_C`` with ``covers: [lo, hi]`` (degC) is the
requirement that the test programme spans the operating range: the setpoints
of every tested mount must reach ``lo`` and ``hi``.

Decision rule (``decision_rule.name``):

``guarded``
    ILAC-G8:2019 guarded acceptance with guard band w = guard_factor * U
    (default w = U, U the expanded uncertainty at k = 2): "pass" when the
    value lies inside the limit by at least w, "fail" when it lies outside
    by more than w, "inconclusive" otherwise.  A characteristic without U is
    "inconclusive" (the rule cannot be applied without an uncertainty).
``simple``
    w = 0 (simple acceptance, shared risk): "pass" inside or on the limit,
    "fail" outside.
"""
from __future__ import annotations

import math

VERDICTS = ("pass", "fail", "inconclusive")
RANGE_CHARACTERISTIC = "operating_range_C"


def guard_band(U, rule):
    """Guard band w (unit of U) of ``rule``; None when the rule needs U and U is absent."""
    if rule["name"] == "simple":
        return 0.0
    if U is None or not math.isfinite(U):
        return None
    return float(rule.get("guard_factor", 1.0)) * float(U)


def decide(value, U, lo, hi, rule):
    """Verdict for one characteristic with limits [lo, hi] (None = unbounded).

    Parameters
    ----------
    value : float
        Estimate (already |value| for an absolute limit), unit of the limits.
    U : float or None
        Expanded uncertainty, same unit.
    lo, hi : float or None
        Lower and upper limit.
    rule : dict
        ``decision_rule`` config (``name``, ``guard_factor``).

    Returns
    -------
    str
        "pass", "fail" or "inconclusive".
    """
    margin = min((value - lo) if lo is not None else math.inf,
                 (hi - value) if hi is not None else math.inf)
    w = guard_band(U, rule)
    if w is None:
        return "inconclusive"
    if margin >= w:
        return "pass"
    if margin < -w:
        return "fail"
    return "inconclusive"


def requirement_text(lim, unit):
    """Human-readable requirement, e.g. '|k0| <= 0.005 g' or '1.2 <= K1 <= 1.5 mA/g'."""
    key = lim["characteristic"]
    if key == RANGE_CHARACTERISTIC:
        lo, hi = lim["covers"]
        return f"test programme spans {lo:g} .. {hi:g} degC"
    sym = f"|{key}|" if lim.get("abs") else key
    lo, hi = lim.get("min"), lim.get("max")
    if lo is not None and hi is not None:
        return f"{lo:g} <= {sym} <= {hi:g} {unit}"
    if hi is not None:
        return f"{sym} <= {hi:g} {unit}"
    return f"{sym} >= {lo:g} {unit}"


def operating_range(out, lim):
    """Conformity entry of the test-programme temperature span.

    The setpoints of each tested mount must reach both ends of
    ``lim['covers']`` (degC).  No measurement uncertainty enters (the
    setpoints are the programme; measured run temperatures, within the
    ingest tolerance of their setpoint, are reported alongside).
    """
    lo, hi = (float(x) for x in lim["covers"])
    runs = out.get("runs", [])
    mounts = sorted({r["mount"] for r in runs})
    spans = {m: (min(r["setpoint_C"] for r in runs if r["mount"] == m),
                 max(r["setpoint_C"] for r in runs if r["mount"] == m)) for m in mounts}
    if spans:
        covered = [max(a for a, _ in spans.values()), min(b for _, b in spans.values())]
        ok = covered[0] <= lo and covered[1] >= hi
    else:
        covered, ok = [None, None], False
    measured = [min(r["temperature_C"] for r in runs), max(r["temperature_C"] for r in runs)] \
        if runs else [None, None]
    return {"characteristic": RANGE_CHARACTERISTIC, "limit": [lo, hi], "unit": "degC",
            "value": covered, "U": None, "verdict": "pass" if ok else "fail",
            "requirement": requirement_text(lim, "degC"),
            "measured_range_C": measured,
            "setpoints_by_mount_C": {m: list(s) for m, s in spans.items()}}


def judge(coeffs, out, cfg):
    """Conformity list for results.json from ``cfg['limits']``.

    Parameters
    ----------
    coeffs : dict
        results.json ``coefficients`` (with U).
    out : dict
        :func:`accelcal.pipeline.process_serial` result (runs, for the
        operating range).
    cfg : dict
        Configuration (``limits``, ``decision_rule``).

    Returns
    -------
    list of dict
        One entry per assessed characteristic: ``characteristic``, ``limit``
        (a number for a maximum, [min, max] for a range, as in the results
        format), ``limit_min``, ``limit_max``, ``abs``, ``unit``, ``value``
        (the estimate, signed), ``U``, ``guard_band``, ``margin`` (distance
        inside the limit, negative outside), ``requirement`` and ``verdict``.
        Characteristics whose value is null are left out (see
        :func:`not_assessed`).
    """
    rule = cfg["decision_rule"]
    res = []
    for lim in cfg["limits"]:
        key = lim["characteristic"]
        if key == RANGE_CHARACTERISTIC:
            res.append(operating_range(out, lim))
            continue
        e = coeffs.get(key)
        if e is None or e.get("value") is None:
            continue
        v = abs(e["value"]) if lim.get("abs") else e["value"]
        lo, hi = lim.get("min"), lim.get("max")
        U = e.get("U")
        margin = min((v - lo) if lo is not None else math.inf,
                     (hi - v) if hi is not None else math.inf)
        res.append({"characteristic": key,
                    "limit": hi if lo is None else ([lo, hi] if hi is not None else lo),
                    "limit_min": lo, "limit_max": hi, "abs": bool(lim.get("abs", False)),
                    "unit": e["unit"], "value": e["value"], "U": U,
                    "guard_band": guard_band(U, rule), "margin": margin,
                    "requirement": requirement_text(lim, e["unit"]),
                    "verdict": decide(v, U, lo, hi, rule)})
    return res


def not_assessed(coeffs, cfg):
    """Configured characteristics that could not be assessed, with the reason."""
    out = []
    for lim in cfg["limits"]:
        key = lim["characteristic"]
        if key == RANGE_CHARACTERISTIC:
            continue
        e = coeffs.get(key)
        if e is None:
            out.append({"characteristic": key, "reason": "not a coefficient of this product"})
        elif e.get("value") is None:
            out.append({"characteristic": key, "reason": e.get("reason", "not determined")})
    return out


def overall(conformity):
    """Overall verdict: "fail" if any fails, else "inconclusive" if any is, else "pass"."""
    v = [c["verdict"] for c in conformity]
    if "fail" in v:
        return "fail"
    if "inconclusive" in v:
        return "inconclusive"
    return "pass"


def statement(res, cfg):
    """Conformity statement for results.json and the certificate.

    Returns
    -------
    dict
        ``verdict`` (overall), ``decision_rule`` (name), ``guard_factor``,
        ``rule_text`` (the configured statement), ``covers`` (characteristics
        assessed), ``not_assessed`` [{characteristic, reason}], ``failed``
        and ``inconclusive`` (characteristic lists).
    """
    conf = res.get("conformity", [])
    rule = cfg["decision_rule"]
    return {"verdict": overall(conf), "decision_rule": rule["name"],
            "guard_factor": 0.0 if rule["name"] == "simple" else float(
                rule.get("guard_factor", 1.0)),
            "rule_text": rule["statement"],
            "covers": [c["characteristic"] for c in conf],
            "not_assessed": not_assessed(res["coefficients"], cfg),
            "failed": [c["characteristic"] for c in conf if c["verdict"] == "fail"],
            "inconclusive": [c["characteristic"] for c in conf
                             if c["verdict"] == "inconclusive"]}
