"""Conformity decisions against the product limits (ILAC-G8 guarded acceptance)."""
from __future__ import annotations


def decide(value, U, lo, hi, rule):
    """Verdict for one characteristic with limits [lo, hi] (None = unbounded).

    Guarded acceptance with guard band w = guard_factor*U: "pass" when the
    value is inside by at least w, "fail" when outside by more than w,
    otherwise "inconclusive".  With ``rule == "simple"`` w = 0.
    """
    w = 0.0 if rule["name"] == "simple" or U is None else rule.get("guard_factor", 1.0) * U
    inside = [(value - lo) if lo is not None else float("inf"),
              (hi - value) if hi is not None else float("inf")]
    margin = min(inside)
    if margin >= w:
        return "pass"
    if margin < -w:
        return "fail"
    return "inconclusive"


def judge(coeffs, out, cfg):
    """Conformity list for results.json from cfg['limits']."""
    rule = cfg["decision_rule"]
    res = []
    for lim in cfg["limits"]:
        key = lim["characteristic"]
        e = coeffs.get(key)
        if e is None or e.get("value") is None:
            continue
        v = e["value"]
        if lim.get("abs"):
            v = abs(v)
        lo, hi = lim.get("min"), lim.get("max")
        res.append({"characteristic": key, "limit": hi if lo is None else [lo, hi]
                    if hi is not None else lo, "unit": e["unit"], "value": e["value"],
                    "U": e.get("U"), "verdict": decide(v, e.get("U"), lo, hi, rule)})
    return res
