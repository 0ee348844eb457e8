"""Data-quality flags of a serial (results.json ``quality_flags``; docs/error-model.md § 6).

The codes of :data:`FLAG_CODES` in certificate order: those known after the
measurement (:func:`programme_flags`) and, after the uncertainty evaluation,
:func:`finish_flags` (drift beyond U rejects the serial).
"""
from __future__ import annotations

import numpy as np

from ..ingest.csv_tables import InputError, reason
from . import series, temperature
from .results_json import COEFF_UNITS

# --------------------------------------------------------------------------------------
# data-quality flags (results.json quality_flags; docs/error-model.md section 6)
# --------------------------------------------------------------------------------------

#: The flag codes (results-format.md, additions after version 1), in certificate order.
FLAG_CODES = ("temperature_drift", "temperature_model_lack_of_fit",
              "temperature_model_unchecked", "drift_extrapolated", "settling")


def flag(code, message, file=None, line=None):
    """One quality flag: ``{code, message, file, line}`` (file relative to the lot folder)."""
    assert code in FLAG_CODES, code
    return {"code": code, "message": message, "file": file, "line": line}


def settling_flags(unsettled, threshold_V, action):
    """One ``settling`` flag per cycle file with blocks that had not settled.

    ``unsettled`` lists (file, stroke, position) of one run.
    """
    by_file = {}
    for f, st, j in unsettled:
        by_file.setdefault(f, {}).setdefault(st, []).append(j)
    out = []
    for f, per in by_file.items():
        where = "; ".join(f"{st} position{'s' if len(js) > 1 else ''} "
                          + ", ".join(str(j) for j in sorted(js)) for st, js in per.items())
        out.append(flag("settling", f"readings still settling at the start of {where} "
                        f"(trend across the block above {threshold_V:g} V); {action}", f))
    return out


def launches_at_T0(launches, R_ohm, K1, h_k0, T0):
    """Stability launches in g, each corrected to T0 with the bias temperature model.

    Each launch is moved by lambdaT * (T_L - T0), T_L its median temperature
    (hinge of the per-run k0, slope of the side T_L lies on): the launch
    means behind k0L then differ by the bias's non-repeatability, not by the
    chamber's temperature at each launch.  One constant per launch, not a
    correction per reading: the launches are taken at T0, where the
    correction is small, and a per-reading correction would add the
    temperature sensor's noise (and every bad reading) to the bias record.

    Returns
    -------
    (list of (time_s, bias_g, temp_C), list of the corrections in g)
    """
    out, corr = [], []
    for L in launches:
        dT = float(np.median(L["temp_C"])) - T0
        c = float(temperature.hinge_eval(dT, 0.0, h_k0["slope_above"], h_k0["slope_below"]))
        out.append((L["time_s"], L["voltage_V"] / R_ohm * 1e3 / K1 - c, L["temp_C"]))
        corr.append(c)
    return out, corr


def programme_flags(runs, launches, cfg, serial):
    """Flags known before the uncertainty evaluation: temperature_model_unchecked and
    drift_extrapolated."""
    out = []
    sps = sorted({int(r["setpoint_C"]) for r in runs})
    if len(sps) <= 3:
        out.append(flag("temperature_model_unchecked",
                        f"{len(sps)} setpoints ({', '.join(f'{x:+d}' for x in sps)} degC): the "
                        "piecewise-linear temperature model has no freedom left to be checked; "
                        "a curvature would go unnoticed (four or more setpoints test it)",
                        f"{serial}/tumble"))
    rc = cfg["random"]
    frac = float(rc.get("drift_min_launch_fraction", 0.5))
    if launches:
        # duration = span of the time stamps plus one sample interval (n readings)
        longest = max(float(L["time_s"][-1] - L["time_s"][0])
                      + (float(np.median(np.diff(L["time_s"]))) if len(L["time_s"]) > 1 else 0.0)
                      for L in launches) / 3600.0
        if longest < frac * rc["horizon_h"]:
            out.append(flag("drift_extrapolated",
                            f"the longest stability launch lasts {longest:.2g} h, shorter than "
                            f"{frac:g} x the drift horizon of {rc['horizon_h']:g} h: "
                            f"k0D = |gammaD| x {rc['horizon_h']:g} h extrapolates the drift "
                            "rate far beyond the record and gets no pass verdict",
                            f"{serial}/stability"))
    return out


#: Family-wise significance level per serial of ``temperature_model_lack_of_fit`` (over
#: the series of :data:`accelcal.science.series.LACK_OF_FIT_SERIES`).
LACK_OF_FIT_ALPHA = 0.05


def _U_without_lack_of_fit(ub, key):
    """U of ``key`` less its hinge lack-of-fit source (root-sum-square), None without U."""
    e = ub["coefficients"].get(key) or {}
    U, k = e.get("U"), e.get("k")
    if U is None or not k:
        return U
    lof = next((b["u"] for b in ub["budget"].get(key, []) if b.get("key") == "hinge"), None)
    if not lof:
        return U
    u = U / k
    return k * float(np.sqrt(max(u * u - lof * lof, 0.0)))


def finish_flags(record, ub, cfg):
    """Flags that need the uncertainty evaluation; rejects a run whose drift exceeds U.

    ``temperature_drift``: a drift rate r (degC/s, :func:`block_temperatures`)
    leaves the item behind the chamber sensor by about r * tau (tau =
    ``ingest.thermal_lag_s``), an error of betaT * r * tau in K1 and of
    lambdaT * r * tau in k0 that no correction to the sensor's reading
    removes.  The larger of the two ratios effect / U (K1 relative, k0 in g)
    is flagged above ``ingest.drift_flag_fraction_of_U`` (1/3) and the run is
    rejected (InputError) above ``ingest.drift_reject_fraction_of_U`` (1).

    ``temperature_model_lack_of_fit`` (four or more setpoints): the hinge
    residual of a reported quantity (k0, K1, k2, k3, deltaO, deltaP) fails
    the chi-square test against the variance the runs' own uncertainties
    predict; the excess is then in U (uncertainty source "hinge").

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The measured record (:func:`accelcal.run.serial.measure`; not changed).
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result.
    cfg : dict

    Returns
    -------
    list of dict
        Every flag of the serial, in certificate order (results.json ``quality_flags``).
    """
    res = record.results
    c = res["coefficients"]
    ing = cfg["ingest"]
    tau = float(ing.get("thermal_lag_s", 120.0))
    f_flag = float(ing.get("drift_flag_fraction_of_U", 1.0 / 3.0))
    f_rej = float(ing.get("drift_reject_fraction_of_U", 1.0))
    T0 = res["reference_temperature_C"]
    K1 = c["K1"]["value"]
    # against U without its lack-of-fit term: a drift makes the runs scatter about the
    # hinge model, and the widening that scatter causes must not excuse the drift itself
    UK1 = _U_without_lack_of_fit(ub, "K1")
    Uk0 = _U_without_lack_of_fit(ub, "k0")
    # the codes made here are made anew: a second evaluation of the same serial (an
    # evaluated record) must not list them twice
    flags = [f for f in record.quality_flags
             if f["code"] not in ("temperature_drift", "temperature_model_lack_of_fit")]
    reasons = []
    for r in record.runs:
        rate = abs(float(r["drift_rate_C_per_s"]))
        dT = r["temperature_C"] - T0
        side = [("1", dT >= 0), ("2", dT <= 0)]
        beta = max((abs(c[f"betaT{i}"]["value"]) for i, on in side
                    if on and c[f"betaT{i}"]["value"] is not None), default=0.0)
        lam = max((abs(c[f"lambdaT{i}"]["value"]) for i, on in side
                   if on and c[f"lambdaT{i}"]["value"] is not None), default=0.0)
        eK1 = beta * 1e-6 * rate * tau                    # relative
        ek0 = lam * rate * tau                            # g
        ratios = []
        if UK1:
            ratios.append((eK1 / (UK1 / K1), f"{eK1 * 1e6:.2g} ppm in K1 against "
                           f"U(K1) = {UK1 / K1 * 1e6:.2g} ppm"))
        if Uk0:
            ratios.append((ek0 / Uk0, f"{ek0 * 1e6:.2g} ug in k0 against "
                           f"U(k0) = {Uk0 * 1e6:.2g} ug"))
        if not ratios:
            continue
        worst, txt = max(ratios)
        rel = f"{res['serial']}/tumble/{r['mount']}/T{r['setpoint_C']:+d}"
        what = (f"run tumble/{r['mount']}/T{r['setpoint_C']:+d}: the chamber temperature "
                f"drifted at {rate * 3600:.2g} degC/h, an error of {txt}")
        why = (f"item lagging the sensor by {tau:g} s; rate from the block medians")
        if worst > f_rej:
            reasons.append(reason(rel, None, f"{what} ({why}): larger than the uncertainty "
                                  f"(limit {f_rej:g} x U). Let the chamber settle and repeat "
                                  "the run"))
        elif worst > f_flag:
            # report.flag_rows prints the part in parentheses once for all runs
            flags.append(flag("temperature_drift", f"{what} ({why}; flagged above "
                              f"{f_flag:.2g} x U; position means corrected to the run's "
                              "mean temperature)", rel))
    if reasons:
        raise InputError(reasons)
    n_sp = len({int(r["setpoint_C"]) for r in record.runs})
    lof = ub.get("lack_of_fit") or {}
    tests = ub.get("lack_of_fit_tests")
    if n_sp >= 4:
        names = [s for s in series.LACK_OF_FIT_SERIES if s in lof]
        if tests is not None:
            # family-wise: the flag's false-alarm rate per serial is 5 %, not 5 % per
            # series tested (Sidak over the m series; U is widened at 5 % per series,
            # the flag marks only what is significant for the serial as a whole)
            m = sum(1 for s in series.LACK_OF_FIT_SERIES if s in tests)
            a_s = 1.0 - (1.0 - LACK_OF_FIT_ALPHA) ** (1.0 / max(m, 1))
            names = [s for s in names if tests.get(s, (1.0,))[0] < a_s]
            level = (f"chi-square test at {100 * LACK_OF_FIT_ALPHA:g} % for the serial, "
                     f"{100 * a_s:.2g} % for each of the {m} series tested")
        else:
            level = "chi-square test at 5 %"
        for name in names:
            sd, dof = lof[name]
            unit = COEFF_UNITS.get(name, "")
            flags.append(flag("temperature_model_lack_of_fit",
                              f"{name}: the piecewise-linear temperature model does not "
                              f"explain the runs within their uncertainty "
                              f"({level}, {dof} degrees of freedom); the "
                              f"excess scatter, {sd:.3g} {unit} per run, is included in U",
                              f"{res['serial']}/tumble"))
    order = {k: i for i, k in enumerate(FLAG_CODES)}     # other codes (stable) at the end
    flags.sort(key=lambda x: order.get(x["code"], len(FLAG_CODES)))
    return flags
