"""Uncertainty evaluation of one serial: the entry points.

Every coefficient of results.json gets an expanded uncertainty ``U`` with a
coverage factor ``k`` (docs/uncertainty.md).  This module only drives the
steps; each concept has its own module:

:mod:`accelcal.uncertainty.budget_sources`
    the error sources: stand limits from lot.yaml (``stand_inputs``), their
    distributions and effects on the model inputs (``build_sources``);
:mod:`accelcal.uncertainty.propagation`
    the measurement model (``Problem``, ``Effects``, ``propagate``), the
    first-order GUM cross-check and the hinge lack of fit;
:mod:`accelcal.uncertainty.adaptive_mc`
    the GUM S1 Monte Carlo in batches until every printed U is stable (JCGM 101
    7.9) and U from the Monte Carlo distribution;
:mod:`accelcal.uncertainty.model_terms`
    model terms from the product type's curvature;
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

from ..science.run_statistics import t0_statistics
from . import model_terms
from .adaptive_mc import monte_carlo
from .budget_sources import SOURCES, build_sources, stand_inputs
from .mc_problem import MC_KEYS, Problem, serial_seed
from .propagation import gum_first_order, lack_of_fit
from .random_components import (
    ASYMMETRIC,
    coverage_probability,
    drift_slope_uncertainty,
    sigma_interval,
    sigma_standard_u,
    student_k,
    welch_satterthwaite,
)


def k_up(k):
    """A coverage factor rounded up to 0.01: U = k * u holds exactly with the printed k.

    Parameters
    ----------
    k : float
        Coverage factor (1).

    Returns
    -------
    float, at least 1.
    """
    return max(math.ceil(k * 100.0 - 1e-9) / 100.0, 1.0)


def random_uncertainties(record, cfg, k):
    """U of the random components from the statistics of their estimates.

    Every symmetric U is ``k * u`` exactly with the k that made it (issue 23):
    Student t(nu_eff) for the drift rate and the drift over the horizon, the
    Welch-Satterthwaite t for k0_random (standard uncertainties combined), the
    configured k for hT; chi-square intervals (``ASYMMETRIC``, bias instability
    included) have U and k null and their interval.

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
    dict {key: {"U", "k", "u", "nu", "interval", "U_basis", "budget": [entries]}}
        ``u`` the standard uncertainty (for an interval: the first-order one,
        :func:`~accelcal.uncertainty.random_components.sigma_standard_u`, used only to combine),
        ``nu`` its degrees of freedom.
    """
    res = record.results["coefficients"]
    p = coverage_probability(k)
    rc = cfg["random"]
    tP = rc["tP"]
    T0 = record.results["reference_temperature_C"]
    got = {}

    def has(key):
        return key in res and res[key].get("value") is not None

    def put(key, u, kk, nu, interval, basis, source):
        if not has(key) or not np.isfinite(u):
            return
        asym = key in ASYMMETRIC
        got[key] = {"U": None if asym else float(kk * u), "k": None if asym else float(kk),
                    "u": float(u), "nu": float(nu),
                    "interval": [float(interval[0]), float(interval[1])],
                    "coverage_probability": p, "U_basis": basis,
                    "budget": [{"source": source, "u": None if asym else float(u),
                                "distribution": basis}]}

    def chi2(key, s, nu, factor, what, source):
        """A tP * sigma component: its chi-square interval."""
        lo, hi = sigma_interval(s, nu, p)
        put(key, factor * sigma_standard_u(s, nu), None, nu, (factor * lo, factor * hi),
            f"chi-square interval, nu = {nu:.4g}{what}", source)

    runs = record.runs
    if any(abs(r["setpoint_C"] - T0) < 0.5 for r in runs) and (has("k1") or has("p")):
        st = t0_statistics(runs, T0, record.R_ohm)
        if has("k1") and st["k1_nu"] > 0:
            chi2("k1", res["k1"]["value"] / tP, st["k1_nu"], tP, "",
                 "scatter of K1 between the cycles of the runs at T0")
        if has("p") and st["noise_nu"] > 0:
            chi2("p", res["p"]["value"] / tP, st["noise_nu"], tP,
                 f" (effective, from the readings' autocorrelation; "
                 f"{st['noise_n_eff']:.0f} effective readings)",
                 "reading-to-reading noise statistics")
    _stability_uncertainties(record, rc, p, k, put, chi2)
    al = record.results.get("allan") or (record.stability or {}).get("allan")
    if al and has("bias_instability"):
        ad, edf = _allan_minimum(al)
        if edf:
            chi2("bias_instability", ad, edf, res["bias_instability"]["value"] / ad,
                 " (equivalent dof of the Allan deviation at its minimum)",
                 "Allan deviation statistics at its minimum")
    if has("hT"):
        _hysteresis_width(record, res, k, put, got)
    _k0_random(res, rc, p, got, put)
    return got


def _hysteresis_width(record, res, k, put, got):
    """hT (g): readout noise of the ramp's bin means and the thermal-lag correction."""
    hy = record.hysteresis or {}
    if not hy.get("noise_g"):
        return
    u_n, u_lag = hT_standard_uncertainty(hy)
    u = math.hypot(u_n, u_lag)
    v = res["hT"]["value"]
    put("hT", u, k, math.inf, (max(v - k * u, 0.0), v + k * u),
        "k times the std of a bin-mean difference"
        + (" and of the thermal-lag correction" if u_lag > 0 else "") + " (normal)",
        "readout noise of the ramp's bin means")
    if u_lag > 0 and "hT" in got:   # the item's thermal lag and its effect (issue 23)
        lag = hy["lag"]
        got["hT"]["budget"] = [
            {"source": "readout noise of the ramp's bin means", "u": u_n,
             "distribution": "normal"},
            {"source": f"item's thermal lag tau = {lag['tau_s']:.3g} s, u(tau) = "
                       f"{lag['u_tau_s']:.3g} s ({lag['source']})", "u": u_lag,
             "distribution": "normal" if "ramp" in lag["source"] else "rectangular"}]


def hT_standard_uncertainty(hyst):
    """(u from the ramp's readout noise, u from the thermal-lag correction) of hT, g.

    Parameters
    ----------
    hyst : dict or None
        The record's hysteresis result (``noise_g``, ``lag``).

    Returns
    -------
    (float, float)
        Standard uncertainties of hT in g: readout noise, thermal-lag correction.
    """
    hy = hyst or {}
    u_n = float(hy.get("noise_g") or 0.0)
    u_lag = float((hy.get("lag") or {}).get("u_hT_g") or 0.0)
    return u_n, u_lag if np.isfinite(u_lag) else float("inf")


def _allan_minimum(al):
    """(Allan deviation at its minimum (g), its equivalent dof or None) of ``allan``."""
    ad = np.asarray(al["adev_g"], float)
    j = int(np.argmin(ad))
    edf = (al.get("edf") or [None] * ad.size)[j]
    if edf is None or not np.isfinite(edf):
        n = int(al.get("n_samples", 0)) or None
        m = int(round(al["tau_s"][j] / al.get("sample_interval_s", al["tau_s"][0])))
        edf = max((n - 2 * m) / m, 1.0) if n else None
    return float(ad[j]), None if edf is None else float(edf)


def _stability_uncertainties(record, rc, p, k, put, chi2):
    """k0L, gammaD, k0D, k0F of :func:`random_uncertainties` (``put``/``chi2`` its writers)."""
    res = record.results["coefficients"]
    tP = rc["tP"]
    det = (record.stability or {}).get("details", {})
    L = record.launches_g or []
    if res.get("k0L", {}).get("value") is not None and det.get("launch_means_g"):
        nu = len(det["launch_means_g"]) - 1
        if nu >= 1:
            chi2("k0L", float(np.std(det["launch_means_g"], ddof=1)), nu, tP, "",
                 f"statistics of {nu + 1} launch means")
    if not L or res.get("gammaD", {}).get("value") is None:
        return
    i = det.get("longest_launch", 0)
    t, b = np.asarray(L[i][0], float), np.asarray(L[i][1], float)
    d = drift_slope_uncertainty(t, b, rc["window_s"])
    if d is None:
        return
    kt = k_up(student_k(p, d["nu_eff"]))
    ug = d["u_g_per_h"]
    g = res["gammaD"]["value"]
    basis = (f"U = k u, k = t(nu_eff = {d['nu_eff']:.1f}) (window means, lag-1 "
             f"autocorrelation {d['rho']:.2f})")
    put("gammaD", ug, kt, d["nu_eff"], (g - kt * ug, g + kt * ug), basis,
        "drift-line fit of the longest launch")
    if res.get("k0D", {}).get("value") is not None:
        uD = ug * rc["horizon_h"]
        v = res["k0D"]["value"]
        put("k0D", uD, kt, d["nu_eff"], (max(v - kt * uD, 0.0), v + kt * uD),
            basis + f"; u = u(gammaD) times {rc['horizon_h']:g} h",
            "drift-line fit of the longest launch")
    if res.get("k0F", {}).get("value") is not None and d["nu_F"] >= 1:
        chi2("k0F", res["k0F"]["value"] / tP, d["nu_F"], tP, " (effective)",
             "statistics of the window means")


def _k0_random(res, rc, p, got, put):
    """k0_random = f sqrt(k0L^2 + k0D^2 + k0F^2) (eq. 3): the components' standard
    uncertainties combined to first order, k = t of the Welch-Satterthwaite dof."""
    parts = ("k0L", "k0D", "k0F")
    if res.get("k0_random", {}).get("value") is None or not all(c in got for c in parts):
        return
    v = res["k0_random"]["value"]
    if v <= 0:
        return
    f = rc["eq3_factor"]
    cu = [(f * f * res[c]["value"] / v * got[c]["u"], got[c]["nu"]) for c in parts]
    u = math.sqrt(sum(x * x for x, _ in cu))
    nu = welch_satterthwaite(cu)
    kk = k_up(student_k(p, nu))
    put("k0_random", u, kk, nu, (max(v - kk * u, 0.0), v + kk * u),
        f"U = k u, u the first-order combination of the standard uncertainties of k0L, "
        f"k0D, k0F (eq. 3), k = t(nu_eff = {nu:.1f}, Welch-Satterthwaite)",
        "k0L, k0D and k0F")


def stand_figures(record, cfg, k):
    """Figures of the stand (not of the item) for results.json ``stand_figures``.

    ``k1_stroke_scatter`` (ppm): tP x the scatter of K1 between single strokes at
    T0 (pooled over the T0 runs), with its chi-square interval: the stand's
    repeatability of one stroke (dividing head, readout), which the earlier k1
    reported (issue 23: k1 is now the item's instability between cycles).

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
    cfg : dict
        Configuration (``random.tP``).
    k : float
        Coverage factor; the interval is at p = erf(k / sqrt 2).

    Returns
    -------
    dict {"k1_stroke_scatter": entry (ppm)} or {} without runs at T0.
    """
    T0 = record.results["reference_temperature_C"]
    if not any(abs(r["setpoint_C"] - T0) < 0.5 for r in record.runs):
        return {}
    st = t0_statistics(record.runs, T0, record.R_ohm)
    if not st["stroke_nu"] > 0:
        return {}
    tP = cfg["random"]["tP"]
    p = coverage_probability(k)
    lo, hi = sigma_interval(st["stroke_sigma"], st["stroke_nu"], p)
    return {"k1_stroke_scatter": {
        "value": tP * st["stroke_sigma"] * 1e6, "unit": "ppm", "U": None, "k": None,
        "coverage_interval": [tP * lo * 1e6, tP * hi * 1e6], "coverage_probability": p,
        "U_basis": f"chi-square interval, nu = {st['stroke_nu']}",
        "note": "tP x the scatter of K1 between single strokes at T0: the stand's "
                "repeatability of one stroke, not the item's scale-factor instability"}}


# --------------------------------------------------------------------------------------
# entry point used by serial.evaluate
# --------------------------------------------------------------------------------------

def _stand_inputs_with_history(record, meta, cfg, k):
    """The stand's inputs and, issue 23, u(hT) / U(hT) for the runs corrected on a branch."""
    hT = (record.results["coefficients"].get("hT") or {}).get("value")
    inp = stand_inputs(meta, cfg, record.R_ohm, hT)
    inp = {**inp, "hT_u_g": math.hypot(*hT_standard_uncertainty(record.hysteresis))}
    inp["hT_U_g"] = k * inp["hT_u_g"] if hT is not None else 0.0
    if any("hysteresis_correction_g" in r for r in record.runs):
        inp["notes"] = {**inp["notes"], "hysteresis": (
            f"measured loop width hT = {hT:.3g} g; thermal history known (started_utc): "
            "each run on a branch corrected to the loop's centre by -+hT/2, "
            f"u(hT) = {inp['hT_u_g']:.3g} g in the budget")}
    return inp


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
    batch = int(n_draws or ucfg.get("mc_draws", 10000))
    # JCGM 101 7.9 adaptive: batches until every printed U is stable
    max_draws = int(ucfg.get("mc_max_draws", 200000)) if ucfg.get("mc_adaptive", True) \
        else batch
    res = record.results
    coeffs = res["coefficients"]
    seed = serial_seed(ucfg.get("seed", 0), res["serial"])
    rng = np.random.default_rng(seed)
    P = Problem(record.runs, record.gamma, record.R_ohm, res["reference_temperature_C"])
    inp = _stand_inputs_with_history(record, meta, cfg, k)
    sources = build_sources(P, inp)
    lof_tests = {}
    lof = lack_of_fit(P, sources, rng, tests=lof_tests)
    # the lack-of-fit term is in U whether or not its test fires (issue 23); a series
    # whose residual is within the predicted scatter has a term of 0
    if any(sd > 0 for sd, _ in lof.values()):
        sources = build_sources(P, inp, {s: v for s, v in lof.items() if v[0] > 0})
    groups = model_terms.terms(P, ucfg)     # the product type's curvature (issue 23)
    terms = model_terms.per_key(groups)
    mc = monte_carlo(P, sources, batch, rng, k, max_draws=max_draws, model_terms=groups)
    gum = gum_first_order(P, sources)
    for key, t in terms.items():    # the model term adds to the output: in quadrature
        if key in gum[0]:
            gum[0][key] = math.hypot(gum[0][key], t)
            gum[1].setdefault(key, {})["model"] = t
    result = _result_head(mc, seed, k, inp, batch, max_draws, lof, lof_tests, terms)
    for key in MC_KEYS:
        e = coeffs.get(key)
        if e is not None and e.get("value") is not None and key in mc["u"]:
            _mc_coefficient(result, key, mc, k, ucfg, sources, gum, terms)
    for key, v in random_uncertainties(record, cfg, k).items():
        result["coefficients"][key] = {"U": v["U"], "k": v["k"],
                                       "coverage_interval": v["interval"],
                                       "coverage_probability": v["coverage_probability"],
                                       "U_basis": v["U_basis"]}
        result["budget"][key] = v["budget"]
        # asymmetric intervals (ASYMMETRIC) have no standard uncertainty to state; a
        # symmetric U is k * u with the k that made it (Student t where that is the method)
        result["u"][key] = None if v["U"] is None else v["u"]
        result["dof"][key] = v["nu"]
    result["stand_figures"] = stand_figures(record, cfg, k)
    result["missing"] = [key for key, e in coeffs.items()
                         if e.get("value") is not None and key not in result["coefficients"]]
    return result


def _result_head(mc, seed, k, inp, batch, max_draws, lof, lof_tests, terms):
    """The fields of :func:`evaluate`'s result that do not depend on the coefficient."""
    return {"coefficients": {}, "budget": {}, "u": {}, "u_gum": {}, "draws": mc["draws"],
            "seed": seed, "coverage_probability": coverage_probability(k),
            "inputs": dict(inp), "missing": [], "dof": {},
            "monte_carlo": {"draws": mc["draws"], "batches": mc["batches"],
                            "batch_draws": batch, "adaptive": mc["converged"] is not None,
                            "converged": mc["converged"], "max_draws": max_draws},
            "lack_of_fit": lof,             # {series: (excess std, dof)}: finish_flags
            "lack_of_fit_tests": lof_tests,  # {series: (p-value, dof)} of every test
            # values with a temperature model at every tested temperature (limits over
            # the range), the draws' covariance (issue 24) and the model term per
            # coefficient (the compensation block)
            "at_temperature": mc.get("at_temperature", {}),
            "covariance": mc.get("covariance"),
            "model_term": {key: math.hypot(terms.get(key, 0.0),
                                           mc["u_source"][key].get("hinge", 0.0))
                           for key in mc["u"]}}


def _mc_coefficient(result, key, mc, k, ucfg, sources, gum, terms):
    """U, k, interval, basis and budget rows of one coefficient of the solve (into result).

    ``coverage_method`` "distribution" (default): k from the coefficient's Monte Carlo
    distribution at p = erf(coverage_factor / sqrt 2), rounded up to 0.01 so that
    U = k * u holds exactly with the printed k; "fixed": U = coverage_factor * u.
    """
    u = mc["u"][key]
    n = mc["draws"]
    p = coverage_probability(k)
    kk, basis = k, f"k * u, u from a Monte Carlo of the solve ({n} draws, GUM S1)"
    if ucfg.get("coverage_method", "distribution") == "distribution" and u > 0:
        kk = k_up(mc["U_p"][key] / u)
        basis = (f"U = k * u with k from the Monte Carlo distribution of the solve "
                 f"({n} draws, GUM S1): the interval centred on the value holding "
                 f"{100 * p:.2f} % of the draws")
        if key in mc["hysteresis_worst"]:
            basis += ", covering the worst hysteresis branch pattern with the other sources"
    if mc["converged"] is not None:
        basis += (f"; adaptive (JCGM 101 7.9), {mc['batches']} batches"
                  + ("" if mc["converged"] else ", stopped at mc_max_draws before U was "
                     "stable to its last printed digit"))
    result["coefficients"][key] = {"U": kk * u, "k": kk,
                                   "coverage_interval": list(mc["interval"][key]),
                                   "U_basis": basis}
    result["u"][key] = u
    result["u_gum"][key] = gum[0].get(key)
    rows = [{"source": SOURCES[sk], "key": sk, "u": mc["u_source"][key][sk],
             "u_gum": gum[1].get(key, {}).get(sk), "distribution": sources[sk].distribution,
             "model": sources[sk].model_text} for sk in sources]
    if terms.get(key):
        rows.append({"source": "temperature-model term (the product type's curvature)",
                     "key": "model", "u": float(terms[key]), "u_gum": float(terms[key]),
                     "distribution": "normal",
                     "model": "uncertainty.temperature_curvature through this serial's "
                              "hinge (value at T0) or the chord of a side with one setpoint"})
    result["budget"][key] = rows
