"""The thermal-history and hysteresis steps of one serial's measurement (issue 23).

:func:`history_step` orders the runs by their ``started_utc`` (:mod:`accelcal.ingest.history`)
and gives each tumble run its branch of the hysteresis loop; :func:`ramp_hysteresis`
measures hT from the thermal ramp with the item's thermal lag removed
(:func:`accelcal.science.hysteresis.hysteresis_with_lag`); :func:`correct_runs` moves every
run on a known branch to the loop's centre (by -+hT/2) before the temperature fits;
:func:`history_results` is what results.json and the certificate say of it.  The
budget's side (u(hT) of the correction, the worst-pattern term where the order is
unknown) is :mod:`accelcal.uncertainty.hysteresis_sources`.  Pure functions.
"""
from __future__ import annotations

import numpy as np

from ..ingest import history
from . import hysteresis, temperature
from .results_json import entry


def ramp_end(ramp, cfg):
    """(last temperature degC, direction of the last leg +1 / -1) of a ramp, or None.

    Parameters
    ----------
    ramp : dict
        Parsed ramp.csv: ``time_s`` (s) and ``temp_C`` (degC) arrays.
    cfg : dict
        Configuration: its ``hysteresis`` section (``bin_C`` degC, optional
        ``smooth_n``, ``dwell_fraction``) splits the legs.

    Returns
    -------
    (float, int) or None
        The ramp's last temperature (degC) and the direction of its last leg (+1
        heating, -1 cooling); None when the ramp has no leg.
    """
    legs = hysteresis.split_legs(ramp["time_s"], ramp["temp_C"],
                                 smooth_n=cfg["hysteresis"].get("smooth_n"),
                                 dwell_fraction=cfg["hysteresis"].get("dwell_fraction", 0.1),
                                 min_span_C=float(cfg["hysteresis"]["bin_C"]))
    if not legs:
        return None
    return float(ramp["temp_C"][-1]), int(legs[-1]["direction"])


def history_step(data, cond, cfg):
    """The order of the runs and each tumble run's hysteresis branch.

    Parameters
    ----------
    data : accelcal.science.measure_steps.Ingested
        The parsed files (cycle files with ``started_utc_s``; launches, ramp).
    cond : accelcal.science.measure_steps.Conditions
    cfg : dict

    Returns
    -------
    (history, reasons)
        :func:`accelcal.ingest.history.order` result; reasons for overlapping times.
    """
    tumble = [(key, cycles) for key, cycles, _ in data.tumble if cycles]
    ramp = data.ramp
    if ramp is not None and ramp.get("started_utc_s") is not None:
        ramp = {**ramp, "ramp_end": ramp_end(ramp, cfg)}
    missing = any(not cycles for _, cycles, _ in data.tumble)
    hist, reasons = history.order(tumble, list(data.launches), ramp, cond.T0_C)
    if missing:       # a run whose files were refused: the serial is rejected anyway
        hist = {**hist, "known": False, "branches": {}}
    return hist, reasons


def ramp_hysteresis(ramp, cond, tm, cfg):
    """hT from the thermal ramp, the item's thermal lag removed (step 6).

    The bias is in g with the temperature model of K1 at each reading's
    temperature.  Returns (hysteresis result or None, results.json entry of hT).

    Parameters
    ----------
    ramp : dict or None
        Parsed ramp.csv: ``time_s`` (s), ``voltage_V`` (V), ``temp_C`` (degC)
        arrays; None when the archive has no ramp.
    cond : accelcal.science.measure_steps.Conditions
        The serial's test conditions: ``R_ohm`` (load resistor, ohm), ``T0_C`` (degC).
    tm : dict
        Hinge fits per series; ``K1`` (mA/g: ``value_at_T0``, ``slope_above``,
        ``slope_below`` per degC) converts the output current (mA) to g.
    cfg : dict
        Configuration: its ``hysteresis`` section
        (:func:`accelcal.science.hysteresis.hysteresis_with_lag`).

    Returns
    -------
    (dict or None, dict)
        :func:`accelcal.science.hysteresis.hysteresis_with_lag` result (None
        without a ramp) and the results.json entry of hT (g), its note stating any
        lag removed (s) and its effect (ug).
    """
    if ramp is None:
        return None, entry("hT", None, "no thermal ramp (thermal/ramp.csv) in the archive")
    h1 = tm["K1"]
    I_mA = ramp["voltage_V"] / cond.R_ohm * 1e3

    def to_bias(T_C):
        """The output in g with K1 at temperature T_C (the item's, once lag-corrected)."""
        return I_mA / temperature.hinge_eval(T_C - cond.T0_C, h1["value_at_T0"],
                                             h1["slope_above"], h1["slope_below"])

    hyst = hysteresis.hysteresis_with_lag(ramp["time_s"], to_bias(ramp["temp_C"]),
                                          ramp["temp_C"], cond.T0_C, cfg["hysteresis"],
                                          to_bias)
    e = hyst["entry"]
    lag = hyst.get("lag") or {}
    if e.get("value") is not None and lag.get("tau_s", 0.0) > 0:
        e = {**e, "note": e["note"] + f"; item's thermal lag {lag['tau_s']:.3g} s "
             f"({lag['source']}) removed: {1e6 * lag['effect_g']:+.3g} ug"}
    return {**hyst, "entry": e}, e


def correct_runs(runs, hist, hyst, gamma):
    """Every tumble run on a known branch moved to the loop's centre.

    The bias of a run on the heating branch sits (b_cool - b_heat)/2 below the
    centre, on the cooling branch as much above (``signed_width_g`` of the ramp:
    cooling minus heating at the loop's widest point, |.| = hT); a run on
    neither branch is left as it is.  The shift is K1 (the run's) times the
    offset on every position mean, so only K0 changes; the raw means
    (``Y_raw_mA``) are shifted, so the drift correction starts from them.

    Parameters
    ----------
    runs : sequence of dict
        Solved runs.
    hist : dict
        :func:`history_step` result (``known``, ``branches``).
    hyst : dict
        :func:`ramp_hysteresis` result (``signed_width_g``).
    gamma : float
        g_local / g_n.

    Returns
    -------
    list of dict
        New runs with ``hysteresis_branch`` and ``hysteresis_correction_g``
        (added to the bias, g); ``runs`` unchanged when the order or hT is unknown.
    """
    from .tumble_runs import resolved

    d = (hyst or {}).get("signed_width_g")
    if not hist.get("known") or d is None:
        return list(runs)
    out = []
    for r in runs:
        br = hist["branches"].get((r["mount"], r["setpoint_C"]))
        s = history.branch_offset_sign(br)
        corr = -s * d / 2.0 + 0.0      # no "-0.0" for a run on neither branch
        K1 = float(r["lsq"]["coeffs"]["K1"])
        Y = np.asarray(r["Y_raw_mA"], float) + K1 * corr
        new = resolved({**r, "Y_raw_mA": Y}, Y, gamma)
        out.append({**new, "hysteresis_branch": br, "hysteresis_correction_g": corr})
    return out


def history_results(runs, hist, hyst):
    """results.json ``thermal_history``: the order and each run's branch and correction.

    None when no file states a start time (results.json then has no such field).

    Parameters
    ----------
    runs : sequence of dict
        Solved tumble runs (``mount``, ``setpoint_C`` degC, ``hysteresis_correction_g``
        g when :func:`correct_runs` corrected them).
    hist : dict or None
        :func:`history_step` result (``sequence``, ``known``, ``n_unstamped_runs``).
    hyst : dict or None
        :func:`ramp_hysteresis` result (its ``lag``: ``tau_s``, ``u_tau_s`` s,
        ``effect_g``, ``u_hT_g`` g), None without a ramp.

    Returns
    -------
    dict or None
        ``order_known``, ``corrected`` (bool), ``method`` (text), ``runs`` (one row
        per file in time order: ``kind``, ``file``, ``started_utc``; tumble runs also
        ``mount``, ``setpoint_C`` degC, ``branch``, ``correction_g`` g) and, with a
        lag, ``thermal_lag`` (s and g); None when no file states a start time.
    """
    if not hist or not hist.get("sequence"):
        return None
    corrected = any("hysteresis_correction_g" in r for r in runs)
    by_key = {(r["mount"], r["setpoint_C"]): r for r in runs}
    rows = []
    for ev in hist["sequence"]:
        row = {"kind": ev["kind"], "file": ev["file"], "started_utc": ev["start_utc"]}
        if ev["kind"] == "tumble":
            m, sp = ev["key"]
            r = by_key.get((m, sp), {})
            row.update(mount=m, setpoint_C=int(sp), branch=ev["branch"] if hist["known"]
                       else None, correction_g=r.get("hysteresis_correction_g"))
        rows.append(row)
    if corrected:
        how = ("order known from started_utc: each run corrected to the loop's centre by "
               "-+hT/2 (u(hT) in the budget); runs on neither branch not corrected")
    elif hist["known"]:
        how = "order known from started_utc; no hT measured (no thermal ramp): not corrected"
    else:
        how = (f"order unknown ({hist['n_unstamped_runs']} tumble run(s) without "
               "started_utc): worst hysteresis branch pattern in U")
    lag = (hyst or {}).get("lag")
    out = {"order_known": bool(hist["known"]), "corrected": corrected, "method": how,
           "runs": rows}
    if lag:
        out["thermal_lag"] = {"tau_s": lag["tau_s"], "u_tau_s": lag["u_tau_s"],
                              "source": lag["source"],
                              "effect_on_hT_g": lag.get("effect_g"),
                              "u_hT_g": lag.get("u_hT_g")}
    return out


def certificate_rows(results):
    """What the certificate prints of ``thermal_history`` (None when results.json has none).

    Parameters
    ----------
    results : dict
        The serial's results.json content (its optional ``thermal_history``, see
        :func:`history_results`: corrections in g, lag in s).

    Returns
    -------
    dict or None
        ``rows`` [[run, started (UTC), branch, correction µg]] of the tumble runs in
        time order, ``method`` (text), ``lag`` (text or None).
    """
    th = results.get("thermal_history")
    if not th:
        return None
    rows = []
    for r in th["runs"]:
        if r["kind"] != "tumble":
            continue
        corr = r.get("correction_g")
        rows.append([f"{r['mount']} {r['setpoint_C']:+d} °C", r["started_utc"],
                     r.get("branch") or "unknown",
                     "–" if corr is None else f"{corr * 1e6:+.1f}"])
    lag = th.get("thermal_lag")
    lag_txt = None
    if lag:
        lag_txt = (f"item's thermal lag on the ramp τ = {lag['tau_s']:.3g} s "
                   f"(u = {lag['u_tau_s']:.2g} s, {lag['source']}); its effect on hT, "
                   f"u = {1e6 * (lag.get('u_hT_g') or 0.0):.2g} µg, is in U(hT)")
    return {"rows": rows, "method": th["method"], "lag": lag_txt}
