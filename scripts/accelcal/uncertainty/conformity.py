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

Where a limit applies is configured per limit (``applies``, issue 23): ``T0``
(the default: values at T0, slopes over their side of T0, random components at
T0) or ``range``: the value is judged at every tested temperature with U at
that temperature (:func:`over_range`), the worst verdict counts.  Each entry
states it (``applies``, ``conditions``).
``simple``
    w = 0 (simple acceptance, shared risk): "pass" inside or on the limit,
    "fail" outside.

A characteristic whose uncertainty is an asymmetric coverage interval (``U``
null, ``coverage_interval`` [low, high]: the chi-square intervals of the
random components) is decided on the interval's ends: "pass" when the whole
interval (its half-widths times the guard factor) lies inside the limits,
"fail" when it lies wholly outside, "inconclusive" otherwise; for an upper
limit that is the interval's upper end.

A characteristic with a limit but no value is "not assessed" (issue 11).  The
overall verdict is then "partial" (the item conforms for the assessed
characteristics only) unless something fails or is inconclusive; a
characteristic marked ``required: true`` in the limits makes it
"inconclusive".  With the ``drift_extrapolated`` quality flag, k0D (and
k0_random, which contains it) get no "pass": at best "inconclusive".
"""
from __future__ import annotations

import math

VERDICTS = ("pass", "fail", "inconclusive", "not assessed")
#: Overall verdicts of the conformity statement (``partial``: conforms for the assessed
#: characteristics, some were not assessed).
OVERALL = ("pass", "partial", "inconclusive", "fail")
#: Characteristics that rest on the drift extrapolated over the horizon.
DRIFT_KEYS = ("k0D", "k0_random")
RANGE_CHARACTERISTIC = "operating_range_C"


def guard_band(U, rule):
    """Guard band w (unit of U) of ``rule``; None when the rule needs U and U is absent.

    Parameters
    ----------
    U : float or None
        Expanded uncertainty, in the characteristic's unit.
    rule : dict
        The decision rule (config ``conformity.decision_rule``: ``name``, ``guard_factor``).

    Returns
    -------
    float or None
        The guard band w, in the unit of U.
    """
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


def decide_interval(iv, lo, hi, rule, value=None):
    """Verdict from an asymmetric coverage interval ``iv`` = [low, high].

    Guarded rule: the interval's half-widths about ``value`` (its midpoint
    when not given) are scaled by ``guard_factor`` (1: the interval itself);
    "pass" when it lies inside [lo, hi], "fail" when wholly outside,
    "inconclusive" otherwise.  Simple rule: the value alone.

    Returns
    -------
    str
        "pass", "fail" or "inconclusive".

    Parameters
    ----------
    iv : sequence of float
        Coverage interval [low, high], in the characteristic's unit.
    lo, hi : float or None
        Limits (None: no such limit), same unit.
    rule : dict
        The decision rule (config ``conformity.decision_rule``: ``name``, ``guard_factor``).
    value : float, optional
        The measured value (default: the interval's midpoint).
    """
    a, b = float(iv[0]), float(iv[1])
    v = 0.5 * (a + b) if value is None else float(value)
    if rule["name"] == "simple":
        return decide(v, 0.0, lo, hi, rule)
    f = float(rule.get("guard_factor", 1.0))
    a, b = v - f * (v - a), v + f * (b - v)
    inside = (lo is None or a >= lo) and (hi is None or b <= hi)
    outside = (lo is not None and b < lo) or (hi is not None and a > hi)
    return "pass" if inside else "fail" if outside else "inconclusive"


def abs_interval(iv):
    """Interval of |x| for x in ``iv``.

    Parameters
    ----------
    iv : sequence of float
        [low, high], in the unit of x.

    Returns
    -------
    list of float
        [low, high] of |x|, same unit.
    """
    a, b = float(iv[0]), float(iv[1])
    if a >= 0:
        return [a, b]
    if b <= 0:
        return [-b, -a]
    return [0.0, max(-a, b)]


def conditions_text(key, record):
    """Conditions under which a characteristic holds, e.g. 'at T0 = 20 degC'.

    Parameters
    ----------
    key : str
        Coefficient name.
    record : accelcal.science.record.SerialRecord
        The serial's record (its results and runs).

    Returns
    -------
    str
        E.g. "at T0 = 20 degC" or the temperature span of a slope (degC).
    """
    res = record.results
    T0 = res.get("reference_temperature_C")
    runs = record.runs
    Ts = [r["temperature_C"] for r in runs]
    t0 = f"T0 = {T0:g} degC" if T0 is not None else "T0"
    if key in ("K0", "K1", "K2", "K3", "MO", "MP", "MiP", "k0", "k2", "k3", "deltaO",
               "deltaP", "deltaIP"):
        return f"at {t0}"
    if key[-1:] in "12" and key[:-1] in ("lambdaT", "betaT", "gammaOT", "gammaPT"):
        if not Ts or T0 is None:
            return "slope of the temperature model"
        return (f"above T0, to {max(Ts):+.1f} degC" if key.endswith("1")
                else f"below T0, to {min(Ts):+.1f} degC")
    if key == "hT":
        return "full width of the loop over the thermal ramp"
    if key in ("k0D", "gammaD"):
        h = (record.stability or {}).get("details", {}).get("horizon_h")
        return f"at {t0}" + (f", {h:g} h horizon" if h and key == "k0D" else "")
    if key in ("k0L", "k0F", "k0_random", "k1", "p", "bias_instability"):
        return f"at {t0}"
    return ""


def k0_over_range(record):
    """k0 over the tested temperature range from its temperature model, or None.

    The model is piecewise linear, so the extremes lie at the coldest and
    warmest run temperatures or at T0.

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The serial's record (its results and runs).

    Returns
    -------
    dict
        ``range_C`` [coldest, warmest] measured run temperature (degC),
        ``min_g``, ``max_g`` of k0(T) and ``max_abs_g``.
    """
    from ..science import temperature

    tm = (record.tmodels or {}).get("k0")
    runs = record.runs
    res = record.results
    if tm is None or not runs:
        return None
    T0 = res["reference_temperature_C"]
    Ts = [min(r["temperature_C"] for r in runs), max(r["temperature_C"] for r in runs)]
    xs = [Ts[0] - T0, 0.0, Ts[1] - T0]
    v = [float(temperature.hinge_eval(x, tm["value_at_T0"], tm["slope_above"],
                                      tm["slope_below"])) for x in xs]
    return {"range_C": [float(Ts[0]), float(Ts[1])], "min_g": min(v), "max_g": max(v),
            "max_abs_g": max(abs(x) for x in v)}


def requirement_text(lim, unit):
    """Human-readable requirement, e.g. '|k0| <= 0.005 g' or '1.2 <= K1 <= 1.5 mA/g'.

    Parameters
    ----------
    lim : dict
        A configured limit (``characteristic``, ``min``/``max``, ``abs`` or ``covers``).
    unit : str
        Unit of the characteristic.

    Returns
    -------
    str
        The requirement as printed.
    """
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


def operating_range(record, lim):
    """Conformity entry of the test-programme temperature span.

    The setpoints of each tested mount must reach both ends of
    ``lim['covers']`` (degC).  No measurement uncertainty enters (the
    setpoints are the programme; measured run temperatures, within the
    ingest tolerance of their setpoint, are reported alongside).

    Returns
    -------
    dict
        The conformity entry of the programme's temperature span (verdict, measured spans).

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The serial's record (its results and runs).
    lim : dict
        The limit entry with ``covers`` [low, high], degC.
    """
    lo, hi = (float(x) for x in lim["covers"])
    runs = record.runs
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


def judge(coeffs, record, cfg):
    """Conformity list for results.json from ``cfg['limits']``.

    Parameters
    ----------
    coeffs : dict
        results.json ``coefficients`` (with U).
    record : accelcal.science.record.SerialRecord
        The serial's record (``runs`` for the operating range and the
        conditions, ``tmodels``, ``stability``, ``quality_flags``).
    cfg : dict
        Configuration (``limits``, ``decision_rule``).

    Returns
    -------
    list of dict
        One entry per configured characteristic: ``characteristic``,
        ``limit`` (a number for a maximum, [min, max] for a range, as in the
        results format), ``limit_min``, ``limit_max``, ``abs``, ``unit``,
        ``value`` (the estimate, signed), ``U``, ``guard_band``, ``margin``
        (distance inside the limit, negative outside), ``requirement``,
        ``conditions`` (e.g. "at T0 = 20 degC") and ``verdict``; with an
        asymmetric interval also ``coverage_interval`` and ``decided_on``; k0
        also ``over_tested_range`` (:func:`k0_over_range`).  A characteristic
        whose value is null has verdict "not assessed", null value and U, its
        ``reason`` and ``required``.
    """
    rule = cfg["decision_rule"]
    flags = {f["code"] for f in record.quality_flags}
    res = []
    for lim in cfg["limits"]:
        key = lim["characteristic"]
        if key == RANGE_CHARACTERISTIC:
            res.append(operating_range(record, lim))
            continue
        e = coeffs.get(key)
        lo, hi = lim.get("min"), lim.get("max")
        limit = hi if lo is None else ([lo, hi] if hi is not None else lo)
        cond = conditions_text(key, record)
        if e is None or e.get("value") is None:
            unit = (e or {}).get("unit", "")
            res.append({"characteristic": key, "limit": limit, "limit_min": lo,
                        "limit_max": hi, "abs": bool(lim.get("abs", False)), "unit": unit,
                        "value": None, "U": None, "guard_band": None, "margin": None,
                        "requirement": requirement_text(lim, unit), "conditions": cond,
                        "required": bool(lim.get("required", False)),
                        "reason": (e or {}).get("reason", "not a coefficient of this product"),
                        "verdict": "not assessed"})
            continue
        v = abs(e["value"]) if lim.get("abs") else e["value"]
        U = e.get("U")
        iv = e.get("coverage_interval")
        margin = min((v - lo) if lo is not None else math.inf,
                     (hi - v) if hi is not None else math.inf)
        item = {"characteristic": key, "limit": limit,
                "limit_min": lo, "limit_max": hi, "abs": bool(lim.get("abs", False)),
                "unit": e["unit"], "value": e["value"], "U": U,
                "guard_band": guard_band(U, rule), "margin": margin,
                "requirement": requirement_text(lim, e["unit"]), "conditions": cond}
        if U is None and iv is not None and all(x is not None for x in iv):
            # asymmetric interval (U null): decided on the interval's ends
            ivv = abs_interval(iv) if lim.get("abs") else [float(iv[0]), float(iv[1])]
            item["coverage_interval"] = [float(iv[0]), float(iv[1])]
            item["decided_on"] = "coverage_interval"
            item["verdict"] = decide_interval(ivv, lo, hi, rule, v)
        else:
            item["verdict"] = decide(v, U, lo, hi, rule)
        item["applies"] = lim.get("applies", "T0")
        if item["applies"] == "range":
            over_range(item, key, lim, record, rule)
        if key in DRIFT_KEYS and "drift_extrapolated" in flags and item["verdict"] == "pass":
            item["verdict"] = "inconclusive"
            item["note"] = ("drift extrapolated beyond the longest launch "
                            "(quality flag drift_extrapolated): no pass verdict")
        if key == "k0":
            rng = k0_over_range(record)
            if rng is not None:
                item["over_tested_range"] = rng
        res.append(item)
    return res


#: verdicts from the best to the worst (the verdict over a range is its worst)
_ORDER = ("pass", "inconclusive", "fail")


def over_range(item, key, lim, record, rule):
    """Judge ``item`` (a value with a temperature model) at every tested temperature.

    ``applies: range`` in the limit (issue 23): the limit holds over the tested
    range, so the value at each tested temperature (its temperature model) is
    judged with U at that temperature (:func:`accelcal.uncertainty.adaptive_mc.at_temperatures`,
    from the joint Monte Carlo distribution of the value at T0 and the slopes);
    the verdict is the worst, ``value``, ``U`` and ``margin`` those of the
    temperature with the smallest margin, ``at_temperatures`` every one.  A key
    without a temperature model keeps its verdict at T0 with a note.

    Parameters
    ----------
    item : dict
        The conformity entry at T0 (updated in place).
    key : str
        Characteristic (k0, K1, deltaO, deltaP).
    lim : dict
        The limit item of the configuration.
    record : accelcal.science.record.SerialRecord
        With ``budget`` (``at_temperature``).
    rule : dict
        ``decision_rule``.

    Returns
    -------
    None
    """
    pts = ((record.budget or {}).get("at_temperature") or {}).get(key)
    lo, hi = lim.get("min"), lim.get("max")
    if not pts:
        item["applies"] = "T0"
        item["note"] = "no temperature model of this characteristic: judged at T0"
        return
    rows = []
    for x in pts:
        v = abs(x["value"]) if lim.get("abs") else x["value"]
        margin = min((v - lo) if lo is not None else math.inf,
                     (hi - v) if hi is not None else math.inf)
        rows.append({"setpoint_C": x["setpoint_C"], "temperature_C": x["temperature_C"],
                     "value": x["value"], "U": x["U"], "k": x["k"], "margin": margin,
                     "verdict": decide(v, x["U"], lo, hi, rule)})
    worst = max(rows, key=lambda r: (_ORDER.index(r["verdict"]), -r["margin"]))
    Ts = [r["temperature_C"] for r in rows]
    item.update(value=worst["value"], U=worst["U"], margin=worst["margin"],
                guard_band=guard_band(worst["U"], rule), verdict=worst["verdict"],
                at_temperatures=rows,
                conditions=f"at every tested temperature, {min(Ts):+.1f} to {max(Ts):+.1f} "
                           f"degC (worst at {worst['temperature_C']:+.1f} degC)")
    item.pop("coverage_interval", None)
    item.pop("decided_on", None)


def not_assessed(coeffs, cfg):
    """Configured characteristics that could not be assessed, with the reason and whether
    the configuration marks them required.

    Returns
    -------
    list of dict
        {characteristic, reason, required} of each configured characteristic not assessed.

    Parameters
    ----------
    coeffs : dict
        results.json ``coefficients``.
    cfg : dict
        The ``conformity`` configuration (``limits``).
    """
    out = []
    for lim in cfg["limits"]:
        key = lim["characteristic"]
        if key == RANGE_CHARACTERISTIC:
            continue
        e = coeffs.get(key)
        req = bool(lim.get("required", False))
        if e is None:
            out.append({"characteristic": key, "reason": "not a coefficient of this product",
                        "required": req})
        elif e.get("value") is None:
            out.append({"characteristic": key, "reason": e.get("reason", "not determined"),
                        "required": req})
    return out


def overall(conformity):
    """Overall verdict of a conformity list.

    "fail" if any characteristic fails; else "inconclusive" if any is, or if a
    required characteristic is not assessed; else "partial" if any is not
    assessed (conforms for the assessed characteristics); else "pass".

    Returns
    -------
    str
        "pass", "partial", "inconclusive" or "fail".

    Parameters
    ----------
    conformity : list of dict
        results.json ``conformity`` entries (``verdict``, ``required``).
    """
    v = [c["verdict"] for c in conformity]
    if "fail" in v:
        return "fail"
    if "inconclusive" in v or any(c["verdict"] == "not assessed" and c.get("required")
                                  for c in conformity):
        return "inconclusive"
    if "not assessed" in v:
        return "partial"
    return "pass"


def statement_text(verdict, not_assessed_keys):
    """The overall statement in words.

    Parameters
    ----------
    verdict : str
        :func:`overall` verdict.
    not_assessed_keys : list of str
        Characteristics not assessed.

    Returns
    -------
    str
        The statement in words.
    """
    na = ", ".join(not_assessed_keys)
    if verdict == "pass":
        return "conforms to the limits listed"
    if verdict == "partial":
        return f"conforms for the assessed characteristics; not assessed: {na}"
    if verdict == "fail":
        return "does not conform to the limits listed" + (f"; not assessed: {na}" if na else "")
    return ("cannot be stated to conform or not to conform to the limits listed"
            + (f"; not assessed: {na}" if na else ""))


def statement(res, cfg):
    """Conformity statement for results.json and the certificate.

    Parameters
    ----------
    res : dict
        results.json with ``conformity``.
    cfg : dict
        The ``conformity`` configuration.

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
    na = not_assessed(res["coefficients"], cfg)
    verdict = overall(conf)
    return {"verdict": verdict, "text": statement_text(verdict, [x["characteristic"]
                                                                 for x in na]),
            "decision_rule": rule["name"],
            "guard_factor": 0.0 if rule["name"] == "simple" else float(
                rule.get("guard_factor", 1.0)),
            "rule_text": rule["statement"],
            "covers": [c["characteristic"] for c in conf if c["verdict"] != "not assessed"],
            "not_assessed": na,
            "required_not_assessed": [x["characteristic"] for x in na if x["required"]],
            "failed": [c["characteristic"] for c in conf if c["verdict"] == "fail"],
            "inconclusive": [c["characteristic"] for c in conf
                             if c["verdict"] == "inconclusive"]}
