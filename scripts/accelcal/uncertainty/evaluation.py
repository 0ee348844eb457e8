"""Uncertainty evaluation of one serial: the entry points.

Every coefficient of results.json gets an expanded uncertainty ``U`` with a
coverage factor ``k`` (docs/uncertainty.md).  This module only drives the
steps; each concept has its own module:

:mod:`accelcal.uncertainty.budget_sources`
    the error sources: stand limits from lot.yaml (``stand_inputs``), their
    distributions and effects on the model inputs (``build_sources``);
:mod:`accelcal.uncertainty.propagation`
    the measurement model (``Problem``, ``Effects``, ``propagate``), the
    GUM S1 Monte Carlo, the first-order GUM cross-check, the hinge lack of
    fit and U from the Monte Carlo distribution;
:mod:`accelcal.uncertainty.random_components`
    chi-square and Student t intervals of the random components (k0L, k1, p,
    gammaD, k0D, k0F, k0_random, bias_instability, hT);
:mod:`accelcal.issuance.formatting` (report side)
    the certificate's budget tables and the rounding of printed numbers.

:func:`evaluate` (used by serial.evaluate) returns U, the coverage
interval and the budget of every coefficient; :func:`random_uncertainties`
those of the random components.  Units: the coefficient's own (results.json).
"""
from __future__ import annotations

import math

import numpy as np

from .budget_sources import SOURCES, build_sources, stand_inputs
from .mc_problem import MC_KEYS, Problem, serial_seed
from .propagation import gum_first_order, lack_of_fit, monte_carlo
from .random_components import (
    ASYMMETRIC,
    coverage_probability,
    drift_slope_uncertainty,
    sigma_interval,
    sigma_U,
    t_quantile,
)


def random_uncertainties(record, cfg, k):
    """U of the random components from the statistics of their estimates.

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The measured record (:func:`accelcal.run.serial.measure`).
    cfg : dict
        Configuration (``random`` section: tP, horizon_h, window_s, eq3_factor).
    k : float
        Coverage factor; intervals are at p = erf(k/sqrt2).

    Returns
    -------
    dict
        {key: {"U", "k", "U_upper", "interval", "coverage_probability", "U_basis",
        "budget": [entries]}}, in the unit of each coefficient (results.json).
    """
    res = record.results["coefficients"]
    p = coverage_probability(k)
    got = {}
    put = _putter(res, got, k, p)
    rc = cfg["random"]
    _stroke_components(record, res, rc["tP"], p, put)
    UL, UD, UF = _launch_components(record, res, rc, p, put)
    if "k0_random" in res and res["k0_random"].get("value") is not None and all(
            x is not None for x in (UL, UD, UF)):
        f = rc["eq3_factor"]
        parts = [(res[c]["value"], U) for c, U in (("k0L", UL), ("k0D", UD), ("k0F", UF))]
        v = res["k0_random"]["value"]
        if v > 0:
            U = f * f / v * math.sqrt(sum((x * u) ** 2 for x, u in parts))
            put("k0_random", U, (max(v - U, 0.0), v + U),
                "first-order combination of the U of k0L, k0D, k0F (eq. 3)",
                "k0L, k0D and k0F")
    _bias_instability(record, res, p, put)
    _hysteresis_width(record, res, k, put, got)
    return got


def _hysteresis_width(record, res, k, put, got):
    """hT (g): readout noise of the ramp's bin means and the thermal-lag correction."""
    hy = record.hysteresis or {}
    if not ("hT" in res and res["hT"].get("value") is not None and hy.get("noise_g")):
        return
    u_n, u_lag = hT_standard_uncertainty(hy)
    U = k * math.hypot(u_n, u_lag)
    v = res["hT"]["value"]
    put("hT", U, (max(v - U, 0.0), v + U), "k times the std of a bin-mean difference"
        + (" and of the thermal-lag correction" if u_lag > 0 else ""),
        "readout noise of the ramp's bin means")
    if u_lag > 0 and "hT" in got:   # the item's thermal lag and its effect (issue 23)
        lag = hy["lag"]
        got["hT"]["budget"] = [
            {"source": "readout noise of the ramp's bin means", "u": u_n,
             "distribution": "normal"},
            {"source": f"item's thermal lag tau = {lag['tau_s']:.3g} s, u(tau) = "
                       f"{lag['u_tau_s']:.3g} s ({lag['source']})", "u": u_lag,
             "distribution": "normal" if "ramp" in lag["source"] else "rectangular"}]


def _putter(res, got, k, p):
    """``put(key, U, interval, basis, source)``: one random component's entry into ``got``."""
    def put(key, U, interval, basis, source):
        if key in res and res[key].get("value") is not None and np.isfinite(U):
            asym = key in ASYMMETRIC
            got[key] = {"U": None if asym else float(U), "k": None if asym else float(k),
                        "U_upper": float(U),
                        "interval": [float(interval[0]), float(interval[1])],
                        "coverage_probability": p,
                        "U_basis": basis.replace("upper side of the chi-square interval",
                                                 "chi-square interval") if asym else basis,
                        "budget": [{"source": source,
                                    "u": None if asym else float(U) / k,
                                    "distribution": basis}]}
    return put


def _stroke_components(record, res, tP, p, put):
    """k1 (ppm) and p (g): the chi-square intervals of the scatter at T0."""
    T0 = record.results["reference_temperature_C"]
    t0_runs = [r for r in record.runs if abs(r["setpoint_C"] - T0) < 0.5]
    # k1 = tP * sigma of K1 between strokes (ppm)
    if "k1" in res and res["k1"].get("value") is not None and t0_runs:
        nu = sum(len(r["per_stroke"]["K1"]) - 1 for r in t0_runs)
        s = res["k1"]["value"] / tP
        U, iv = sigma_U(s, nu, p, tP)
        put("k1", U, iv, f"upper side of the chi-square interval, nu = {nu}",
            "scatter of K1 between strokes at T0")
    # p = tP * reading-to-reading noise
    if "p" in res and res["p"].get("value") is not None and t0_runs:
        nu = int(sum(int(np.sum(np.asarray(r["n_readings"]) - 1)) for r in t0_runs))
        s = res["p"]["value"] / tP
        U, iv = sigma_U(s, nu, p, tP)
        put("p", U, iv, f"upper side of the chi-square interval, nu = {nu}",
            "reading-to-reading noise statistics")


def _launch_components(record, res, rc, p, put):
    """k0L, gammaD, k0D, k0F from the launches; returns their U (g; None if not made)."""
    tP = rc["tP"]
    st = record.stability or {}
    det = st.get("details", {})
    L = record.launches_g or []
    UL = UD = UF = None
    if "k0L" in res and res["k0L"].get("value") is not None and det.get("launch_means_g"):
        nu = len(det["launch_means_g"]) - 1
        s = float(np.std(det["launch_means_g"], ddof=1))
        UL, iv = sigma_U(s, nu, p, tP)
        put("k0L", UL, iv, f"upper side of the chi-square interval, nu = {nu}",
            f"statistics of {nu + 1} launch means")
    if not (L and "gammaD" in res and res["gammaD"].get("value") is not None):
        return UL, UD, UF
    i = det.get("longest_launch", 0)
    t, b = np.asarray(L[i][0], float), np.asarray(L[i][1], float)
    d = drift_slope_uncertainty(t, b, rc["window_s"])
    if d is None:
        return UL, UD, UF
    kt = t_quantile(0.5 + p / 2, d["nu_eff"])
    Ug = kt * d["u_g_per_h"]
    g = res["gammaD"]["value"]
    basis = (f"Student t, nu_eff = {d['nu_eff']:.1f} (window means, lag-1 "
             f"autocorrelation {d['rho']:.2f})")
    put("gammaD", Ug, (g - Ug, g + Ug), basis, "drift-line fit of the longest launch")
    if "k0D" in res and res["k0D"].get("value") is not None:
        UD = Ug * rc["horizon_h"]
        v = res["k0D"]["value"]
        put("k0D", UD, (max(v - UD, 0.0), v + UD), basis + f", times {rc['horizon_h']:g} h",
            "drift-line fit of the longest launch")
    if "k0F" in res and res["k0F"].get("value") is not None and d["nu_F"] >= 1:
        sF = res["k0F"]["value"] / tP
        UF, iv = sigma_U(sF, d["nu_F"], p, tP)
        put("k0F", UF, iv, f"upper side of the chi-square interval, nu_eff = "
            f"{d['nu_F']:.1f}", "statistics of the window means")
    return UL, UD, UF


def _bias_instability(record, res, p, put):
    """bias_instability (g): the chi-square interval of the Allan deviation at its minimum."""
    st = record.stability or {}
    al = record.results.get("allan") or st.get("allan")
    if not (al and "bias_instability" in res and res["bias_instability"].get("value")
            is not None):
        return
    ad = np.asarray(al["adev_g"], float)
    j = int(np.argmin(ad))
    edf = (al.get("edf") or [None] * ad.size)[j]
    if edf is None or not np.isfinite(edf):
        n = int(al.get("n_samples", 0)) or None
        m = int(round(al["tau_s"][j] / al.get("sample_interval_s", al["tau_s"][0])))
        edf = max((n - 2 * m) / m, 1.0) if n else None
    if edf:
        lo, hi = sigma_interval(float(ad[j]), float(edf), p)
        v = res["bias_instability"]["value"]
        scale = v / float(ad[j])
        put("bias_instability", (hi - ad[j]) * scale, (lo * scale, hi * scale),
            f"upper side of the chi-square interval of the Allan deviation, "
            f"edf = {edf:.1f}", "Allan deviation statistics at its minimum")


def _mc_coefficient(key, mc, k, n, method):
    """U, k, coverage interval and U basis of a coefficient from the Monte Carlo ``mc``."""
    u = mc["u"][key]
    lo, hi = mc["interval"][key]
    kk, basis = k, f"k * u, u from a Monte Carlo of the solve ({n} draws, GUM S1)"
    if method == "distribution" and u > 0:
        # the coverage factor of the combined error's own distribution, rounded up
        # to 0.01 so that U = k * u holds exactly with the printed k
        kk = max(math.ceil(mc["U_p"][key] / u * 100.0 - 1e-9) / 100.0, 1.0)
        basis = (f"U = k * u with k from the Monte Carlo distribution of the solve "
                 f"({n} draws, GUM S1): the interval centred on the value holding "
                 f"{100 * coverage_probability(k):.2f} % of the draws")
        if key in mc["hysteresis_worst"]:
            basis += ", covering the worst hysteresis branch pattern with the other sources"
    return {"U": kk * u, "k": kk, "coverage_interval": [lo, hi], "U_basis": basis}


def hT_standard_uncertainty(hyst):
    """(u from the ramp's readout noise, u from the thermal-lag correction) of hT, g."""
    hy = hyst or {}
    u_n = float(hy.get("noise_g") or 0.0)
    u_lag = float((hy.get("lag") or {}).get("u_hT_g") or 0.0)
    return u_n, u_lag if np.isfinite(u_lag) else float("inf")


# --------------------------------------------------------------------------------------
# entry point used by serial.evaluate
# --------------------------------------------------------------------------------------

def evaluate(record, meta, cfg, n_draws=None):
    """Expanded uncertainties and budgets of every coefficient of one serial.

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The measured record (:func:`accelcal.run.serial.measure`: ``runs``,
        ``gamma``, ``R_ohm``, ``results`` ...).
    meta : dict
        Validated lot.yaml (``stand.uncertainty``).
    cfg : dict
        Configuration (``uncertainty``: coverage_factor, mc_draws, seed,
        optional voltmeter_error, sense_resistor_resolution_ohm,
        stated_calibrations: the policy for a stated calibration lot.yaml lacks).
    n_draws : int, optional
        Override of ``mc_draws`` (tests).

    Returns
    -------
    dict
        ``coefficients`` {key: {"U", "k", "coverage_interval", "U_basis"}};
        ``budget`` {key: [{"source", "u", "u_gum", "distribution",
        "model"}]} with u in the coefficient's unit; ``u`` and ``u_gum``
        {key: combined standard uncertainty}; ``inputs`` (stand limits);
        ``draws``, ``seed``; ``missing`` (non-null coefficients without U).
        Numbers only: the certificate's budget tables are built from it on
        the report side (:func:`accelcal.issuance.formatting.budget_tables`).
    """
    ucfg = cfg.get("uncertainty", {})
    k = float(ucfg.get("coverage_factor", 2.0))
    # "distribution" (default): k of each coefficient from its Monte Carlo distribution
    # at p = erf(coverage_factor / sqrt 2); "fixed": U = coverage_factor * u throughout
    method = ucfg.get("coverage_method", "distribution")
    n = int(n_draws or ucfg.get("mc_draws", 10000))
    res = record.results
    coeffs = res["coefficients"]
    serial = res["serial"]
    seed = serial_seed(ucfg.get("seed", 0), serial)
    rng = np.random.default_rng(seed)
    P = Problem(record.runs, record.gamma, record.R_ohm, res["reference_temperature_C"])
    hT = (coeffs.get("hT") or {}).get("value")
    inp = stand_inputs(meta, cfg, record.R_ohm, hT)
    # issue 23: u(hT) for the correction of the runs on a known branch
    inp = {**inp, "hT_u_g": math.hypot(*hT_standard_uncertainty(record.hysteresis))}
    inp["hT_U_g"] = k * inp["hT_u_g"] if hT is not None else 0.0
    if any("hysteresis_correction_g" in r for r in record.runs):
        inp["notes"] = {**inp["notes"], "hysteresis": (
            f"measured loop width hT = {hT:.3g} g; thermal history known (started_utc): "
            "each run on a branch corrected to the loop's centre by -+hT/2, "
            f"u(hT) = {inp['hT_u_g']:.3g} g in the budget")}
    sources = build_sources(P, inp)
    lof_tests = {}
    lof = lack_of_fit(P, sources, rng, tests=lof_tests)
    if lof:
        sources = build_sources(P, inp, lof)
    mc = monte_carlo(P, sources, n, rng, k)
    u_gum, u_gum_src = gum_first_order(P, sources)
    result = {"coefficients": {}, "budget": {}, "u": {}, "u_gum": {}, "draws": n,
              "seed": seed, "coverage_probability": coverage_probability(k),
              "inputs": {kk: v for kk, v in inp.items()}, "missing": []}
    # the draws' covariance of the MC keys (issue 24: results.json compensation block)
    result["covariance"] = mc.get("covariance")
    result["lack_of_fit"] = lof   # {series: (excess std, dof)}: pipeline.finish_flags
    result["lack_of_fit_tests"] = lof_tests   # {series: (p-value, dof)} of every test
    for key in MC_KEYS:
        e = coeffs.get(key)
        if e is None or e.get("value") is None or key not in mc["u"]:
            continue
        u = mc["u"][key]
        result["coefficients"][key] = _mc_coefficient(key, mc, k, n, method)
        result["u"][key] = u
        result["u_gum"][key] = u_gum.get(key)
        result["budget"][key] = [
            {"source": SOURCES[sk], "key": sk, "u": mc["u_source"][key][sk],
             "u_gum": u_gum_src.get(key, {}).get(sk), "distribution": sources[sk].distribution,
             "model": sources[sk].model_text} for sk in sources]
    for key, v in random_uncertainties(record, cfg, k).items():
        result["coefficients"][key] = {"U": v["U"], "k": v["k"],
                                       "coverage_interval": v["interval"],
                                       "coverage_probability": v["coverage_probability"],
                                       "U_basis": v["U_basis"]}
        result["budget"][key] = v["budget"]
        # asymmetric intervals (ASYMMETRIC) have no standard uncertainty to state
        result["u"][key] = None if v["U"] is None else v["U"] / k
    for key, e in coeffs.items():
        if e.get("value") is not None and key not in result["coefficients"]:
            result["missing"].append(key)
    return result
