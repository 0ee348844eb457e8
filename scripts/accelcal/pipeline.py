"""The steps of one serial's measurement: archive files -> solved runs, fits, components.

Pure functions, no writing; :func:`accelcal.serial.measure` runs them in order:
ingest (:func:`ingest_serial`: list, read, validate the files), solve the runs
(:func:`solve_runs`), temperature models (:func:`temperature_models`,
:func:`coefficients_at_T0`), drift correction (:func:`correct_drift`, iterated
with the fits; :func:`residual_reasons`), random components
(:func:`stroke_components`, :func:`stability_step`) and hysteresis
(:func:`hysteresis_step`); the quality flags (:func:`programme_flags`, and after
the uncertainty evaluation :func:`finish_flags`).  Bad data is an
:class:`~accelcal.ingest.InputError` with every reason found.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import archive, ingest, model, series, temperature
from .ingest import InputError, reason
from .results_json import COEFF_UNITS, entry

G_N = model.G_N_M_S2


class SerialInputs:
    """Lists and reads the files of one serial; records sha256 of each read."""

    def __init__(self, lot_dir, serial):
        self.lot_dir = Path(lot_dir)
        self.serial = serial
        self.root = self.lot_dir / serial
        self.hashes = {}

    def rel(self, p):
        return Path(p).relative_to(self.lot_dir).as_posix()

    #: largest input file read, bytes (a stand file is a few MB; anything far larger is not one)
    max_file_bytes = archive.MAX_FILE_BYTES

    def read(self, p):
        """Bytes of ``p`` (regular files only, at most ``max_file_bytes``); raises InputError.

        :func:`accelcal.archive.read_regular`: never follows a link, never opens a
        FIFO, socket or device, the size is checked before reading.
        """
        try:
            raw = archive.read_regular(p, self.max_file_bytes)
        except archive.Refused as e:
            raise InputError([reason(self.rel(p), None, f"{Path(p).name} {e}")]) from e
        self.hashes[self.rel(p)] = hashlib.sha256(raw).hexdigest()
        return raw


def discover_runs(inp):
    """Tumble runs present in the serial's folder.

    Returns
    -------
    (runs, reasons)
        ``runs`` maps (mount, setpoint in degC) to the cycle files in cycle
        order; ``reasons`` lists badly named folders and files, entries that
        are not folders / regular files (:func:`accelcal.ingest.run_files`,
        :func:`~accelcal.ingest.setpoint_dir_problem`)
        and gaps in the cycle numbering (cycle files count from 1 without gaps).
    """
    runs, reasons = {}, []
    tdir = inp.root / "tumble"
    kind, _ = archive.lstat_kind(tdir)
    if kind != "folder":
        return runs, [reason(inp.rel(tdir), None, "no tumble folder: no tumble run was "
                             "recorded for this serial" if kind is None else
                             f"tumble {archive.refusal(kind, 'a folder')}")]
    for mname, mkind in archive.list_dir(tdir):
        mdir = tdir / mname
        if mname not in ("OA", "PA") or mkind != "folder":
            reasons.append(reason(inp.rel(mdir), None, f"'{mname}' "
                                  + (archive.refusal(mkind, "a mount folder")
                                     if mname in ("OA", "PA") else
                                     "is an unknown mount folder (expected OA or PA)")))
            continue
        for sname, skind in archive.list_dir(mdir):
            sdir = mdir / sname
            m = ingest.SETPOINT_DIR.match(sname)
            if not m or skind != "folder":
                reasons.append(reason(inp.rel(sdir), None, ingest.setpoint_dir_problem(
                    sname, skind)))
                continue
            cyc, more = ingest.run_files(archive.list_dir(sdir), inp.rel(sdir),
                                         ingest.CYCLE_FILE, "cycle<c>.csv")
            reasons += more
            cyc = {n: sdir / name for n, name in cyc.items()}
            key = (mdir.name, int(m.group(1)))
            gaps = [n for n in range(1, max(cyc, default=0) + 1) if n not in cyc]
            if gaps:
                reasons.append(reason(inp.rel(sdir), None, "cycle file(s) "
                                      + ", ".join(f"cycle{n}.csv" for n in gaps)
                                      + f" missing in run tumble/{key[0]}/T{key[1]:+d} "
                                      "(cycles count from 1 without gaps)"))
            runs[key] = [cyc[c] for c in sorted(cyc)]
    return runs, reasons


def required_setpoints(cfg, T0):
    """Setpoints (whole degC) every tested mount must have: the configured ones, T0 and the
    ends of the operating range."""
    prog = cfg["programme"]
    sps = set(int(x) for x in prog["setpoints_C"]) | {int(round(T0))}
    sps |= {int(round(x)) for x in prog.get("operating_range_C", [])}
    return sorted(sps)


def check_programme(runs, cfg, inp, T0):
    """Reasons for missing runs of the required test programme.

    Required mounts (config ``programme.required_mounts``, default OA) must
    be present; an optional mount (PA) may be absent entirely ("not tested"),
    but a mount that is present must be complete: every required setpoint
    with at least ``min_cycles`` cycle files.
    """
    prog = cfg["programme"]
    reasons = []
    mounts_present = sorted({m for m, _ in runs})
    for mount in ("OA", "PA"):
        required = mount in prog["required_mounts"]
        if not required and mount not in mounts_present:
            continue  # optional mount wholly absent: "not tested"
        why = "required by the test programme" if required else (
            f"required because mount {mount} was tested (a tested mount must be complete)")
        for sp in required_setpoints(cfg, T0):
            key = (mount, sp)
            rel = f"{inp.serial}/tumble/{mount}/T{sp:+d}"
            if key not in runs:
                reasons.append(reason(rel, None, f"missing run tumble/{mount}/T{sp:+d} {why}"))
                continue
            n = len(runs[key])
            if n < prog["min_cycles"]:
                reasons.append(reason(rel, None, f"run tumble/{mount}/T{sp:+d} has {n} cycle "
                                      f"files, {prog['min_cycles']} required"))
    return reasons


def block_temperatures(cycles):
    """Smoothed temperature of every position block of a run, and the run's drift rate.

    The block medians of ``temp_C`` (one bad reading does not move a median)
    of each cycle file are fitted with a straight line in time, T = a_c +
    b_c * t (the clock may restart in each file and the pause between files
    is not recorded).  The least-squares slope of the 18 block medians of a
    cycle is robust to single readings and to the sensor's resolution steps,
    unlike the max - min span of the raw readings; the run's drift rate is the
    largest |b_c| of its cycles.

    Returns
    -------
    dict
        ``T_C`` (n_strokes, 9) smoothed block temperatures, degC, in the
        stroke order of :func:`solve_run`; ``raw_C`` the block medians;
        ``rate_C_per_s`` the signed slope of the cycle with the largest |b_c|
        (degC/s, 0 with fewer than 3 blocks); ``resid_sd_C`` rms scatter of the
        block medians about the lines, degC.
    """
    Tm, tm = [], []
    for cd in cycles:
        Tm.append(np.concatenate([np.asarray(cd.strokes[st].temp_C, float)
                                  for st in ("FS", "BS")]))
        tm.append(np.concatenate([np.asarray(cd.strokes[st].time_s, float)
                                  for st in ("FS", "BS")]))
    fit, rate, res = [], 0.0, []
    for T, t in zip(Tm, tm):
        ok = np.isfinite(T) & np.isfinite(t)
        f = np.full(T.shape, np.nanmean(T) if ok.any() else np.nan)
        if ok.sum() >= 3 and np.ptp(t[ok]) > 0:
            b, a = np.polyfit(t[ok], T[ok], 1)
            f = a + b * np.where(np.isfinite(t), t, np.nanmean(t))
            if abs(b) > abs(rate):
                rate = float(b)
        res.append((T - f)[ok])
        fit.append(f)
    r = np.concatenate(res) if res else np.zeros(0)
    shape = (2 * len(cycles), 9)
    return {"T_C": np.concatenate(fit).reshape(shape),
            "raw_C": np.concatenate(Tm).reshape(shape), "rate_C_per_s": rate,
            "resid_sd_C": float(np.sqrt(np.mean(r**2))) if r.size else 0.0}


def resolved(run, Y, gamma):
    """A copy of ``run`` solved again from position means ``Y`` (n_strokes, 9) mA."""
    return {**run, "Y_mA": Y, "lsq": model.solve_lsq(Y, gamma, run["mount"]),
            "cf": model.solve_closed_form(Y, gamma, run["mount"]),
            "per_stroke": model.solve_per_stroke(Y, gamma, run["mount"])}


def solve_run(mount, setpoint, cycles, R_ohm, gamma):
    """Solve one tumble run (all cycles and strokes together)."""
    Y = []
    for cd in cycles:
        for st in ("FS", "BS"):
            Y.append(cd.strokes[st].mean_V / R_ohm * 1e3)  # V / ohm -> A -> mA
    Y = np.array(Y)
    lsq = model.solve_lsq(Y, gamma, mount)
    cf = model.solve_closed_form(Y, gamma, mount)
    per_stroke = model.solve_per_stroke(Y, gamma, mount)
    bt = block_temperatures(cycles)
    noise_V = np.sqrt(np.nanmean([cd.strokes[s].noise_V ** 2 for cd in cycles
                                  for s in ("FS", "BS")]))
    n_read = np.array([cd.strokes[s].n_used for cd in cycles for s in ("FS", "BS")])
    unsettled = [(cd.file, s, j) for cd in cycles for s in ("FS", "BS")
                 for j in cd.strokes[s].unsettled]
    counts = {k: int(sum(getattr(cd.strokes[s], k) for cd in cycles for s in ("FS", "BS")))
              for k in ("n_overload", "n_out_of_range", "n_spikes", "n_trimmed")}
    counts["n_unsettled_blocks"] = len(unsettled)
    # per stroke direction and position, the blocks of every cycle (p's noise, issue 23)
    noise_blocks = {}
    for cd in cycles:
        for s in ("FS", "BS"):
            for j, d in (getattr(cd.strokes[s], "block_dev_V", None) or {}).items():
                noise_blocks.setdefault(f"{s}{j}", []).append(d)
    return {
        "mount": mount, "setpoint_C": setpoint,
        # mean of the block medians: one bad temperature reading does not move it
        "temperature_C": float(np.nanmean(bt["raw_C"])),
        "temp_min_C": float(min(cd.temp_min_C for cd in cycles)),
        "temp_max_C": float(max(cd.temp_max_C for cd in cycles)),
        "Y_mA": Y, "Y_raw_mA": Y, "lsq": lsq, "cf": cf, "per_stroke": per_stroke,
        "block_T_C": bt["T_C"], "drift_rate_C_per_s": bt["rate_C_per_s"],
        "block_T_resid_sd_C": bt["resid_sd_C"],
        "noise_mA": float(noise_V / R_ohm * 1e3), "n_readings": n_read,
        "noise_blocks_V": noise_blocks,
        "counts": counts, "unsettled": unsettled, "files": [cd.file for cd in cycles],
    }


def physics_checks(run, cfg, rel, parts=("values", "residual")):
    """Reasons a line operator understands, for a run whose solution is implausible.

    ``parts`` selects the checks: "values" (K1, k0, k2, k3, delta ranges) and
    "residual" (rms of the eq. 1 fit), which the pipeline applies after the
    drift correction (a drift inside the run is not a bad fit).

    Parameters
    ----------
    run : dict
        A solved run (:func:`solve_run`).
    cfg : dict
        Configuration; section ``sanity``: ``K1_mA_per_g`` [lo, hi] (mA/g),
        ``abs_k0_g`` (g), ``max_residual_g`` (g rms), optional
        ``abs_k2_g_per_g2``, ``abs_k3_g_per_g3`` (g/g^2, g/g^3),
        ``abs_delta_rad`` (rad).
    rel : str
        Run folder relative to the lot folder.
    """
    s = cfg["sanity"]
    c = run["lsq"]["coeffs"]
    K1 = float(c["K1"])
    out = []
    where = f"tumble/{run['mount']}/T{run['setpoint_C']:+d}"
    if not np.isfinite(K1):
        return [reason(rel, None, f"{where}: the calibration equations could not be solved "
                       "(readings inconsistent)")]
    if K1 < 0:
        out.append(reason(rel, None, f"{where}: negative scale factor K1 = {K1:.4g} mA/g: "
                          "the output falls when IA points up. Is the accelerometer mounted "
                          "reversed (IA down in position 1) or the voltmeter leads swapped?"))
        return out
    lo, hi = s["K1_mA_per_g"]
    if not lo <= K1 <= hi:
        out.append(reason(rel, None, f"{where}: scale factor K1 = {K1:.4g} mA/g is far outside "
                          f"the plausible range {lo}..{hi} mA/g for this product (wrong sense "
                          "resistor in lot.yaml, or wiring?)"))
        return out
    k0 = float(c["K0"]) / K1
    if "values" not in parts:
        pass
    elif abs(k0) > s["abs_k0_g"]:
        out.append(reason(rel, None, f"{where}: bias {k0 * 1e3:.3g} mg is far outside the "
                          f"plausible range (|k0| <= {s['abs_k0_g'] * 1e3:g} mg): wrong "
                          "voltmeter zero or a damaged accelerometer?"))
    for key, lim_key, unit, scale, label in (
            ("K2", "abs_k2_g_per_g2", "ug/g^2", 1e6, "second-order nonlinearity k2"),
            ("K3", "abs_k3_g_per_g3", "ug/g^3", 1e6, "third-order nonlinearity k3"),
            ("M", "abs_delta_rad", "mrad", 1e3, "base-plane error (cross-axis) delta")):
        lim = s.get(lim_key)
        if lim is None or key not in c or "values" not in parts:
            continue
        val = float(c[key]) / K1
        if not abs(val) <= lim:
            out.append(reason(rel, None, f"{where}: {label} = {val * scale:.4g} {unit} is far "
                              f"outside the plausible range (|value| <= {lim * scale:g} {unit}):"
                              " check the mounting of the accelerometer on the fixture and "
                              "the dividing-head positions"))
    rms_g = float(run["lsq"]["rms_residual_mA"]) / K1
    if "residual" in parts and not rms_g <= s["max_residual_g"]:
        noise_g = float(run.get("noise_mA", float("nan"))) / K1
        noise_txt = (f", while the readings themselves scatter by only {noise_g * 1e6:.1f} ug"
                     if np.isfinite(noise_g) else "")
        out.append(reason(rel, None, f"{where}: the position means do not fit the calibration "
                          f"model: residual {rms_g * 1e6:.0f} ug rms (limit "
                          f"{s['max_residual_g'] * 1e6:.0f} ug){noise_txt}. A position may have "
                          "slipped, the head was not where the file says, or readings belong to "
                          "another attitude"))
    return out


def temperature_models(runs, T0):
    """Hinge fit of every series of :data:`accelcal.series.SERIES` that has runs.

    Returns
    -------
    dict
        {name: :func:`accelcal.temperature.hinge_fit` result with ``dT_C``
        (run temperature - T0, degC), ``y`` (the per-run quantity) and
        ``runs`` ((mount, setpoint) of each run) added}, in the table's order.
    """
    det = {}
    for name in series.SERIES:
        rs = series.runs_of(name, runs)
        if not rs:
            continue
        dT = np.array([r["temperature_C"] - T0 for r in rs])
        y = np.array([series.per_run_value(name, r["lsq"]["coeffs"]) for r in rs])
        h = temperature.hinge_fit(dT, y)
        h["dT_C"] = dT
        h["y"] = y
        h["runs"] = [(r["mount"], r["setpoint_C"]) for r in rs]
        det[name] = h
    return det


def correct_drift(runs, tm, T0, gamma):
    """Correct every position block of every run to the run's mean temperature.

    With the fitted hinge models of K1 and k0 (c(T) = K1(T) * (k0(T) + f(a)),
    eq. 1 in g units), a block read at T_b is moved to the run temperature
    T_r: Y_c = Y * K1(T_r)/K1(T_b) + K1(T_r) * (k0(T_r) - k0(T_b)).  The
    base-plane slopes (gammaT, ~1e-6 rad/degC) are not corrected.  Always from
    the raw position means (``Y_raw_mA``), so calling it again with refitted
    models iterates.

    Returns
    -------
    list of dict
        The runs solved again from the corrected means (``runs`` is not changed).
    """
    h1, hk = tm["K1"], tm["k0"]

    def K1(dT):
        return temperature.hinge_eval(dT, h1["value_at_T0"], h1["slope_above"],
                                      h1["slope_below"])

    def k0(dT):
        return temperature.hinge_eval(dT, hk["value_at_T0"], hk["slope_above"],
                                      hk["slope_below"])

    out = []
    for r in runs:
        dTr = r["temperature_C"] - T0
        dTb = np.asarray(r["block_T_C"], float) - T0
        Y = np.asarray(r["Y_raw_mA"], float)
        Yc = Y * (K1(dTr) / K1(dTb)) + K1(dTr) * (k0(dTr) - k0(dTb))
        out.append(resolved(r, Yc, gamma))
    return out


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
#: the series of :data:`accelcal.series.LACK_OF_FIT_SERIES`).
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
    record : accelcal.record.SerialRecord
        The measured record (:func:`accelcal.serial.measure`; not changed).
    ub : dict
        :func:`accelcal.uncertainty.evaluate` result.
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


# --------------------------------------------------------------------------------------
# the steps of one serial's measurement, in the order accelcal.serial.measure runs them;
# each returns new values (reasons instead of raising where the orchestrator collects)
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Conditions:
    """What lot.yaml says of one serial's test (units in the names)."""

    serial: str
    R_ohm: float          #: sense resistor
    T0_C: float           #: reference temperature
    g_local_m_s2: float
    gamma: float          #: g_local / g_n
    range_V: float        #: voltmeter range


def conditions(meta, serial_entry):
    """:class:`Conditions` of a serial from lot.yaml (``meta``) and its entry."""
    g_local = float(meta["stand"]["g_local_m_s2"])
    return Conditions(serial=serial_entry["serial"],
                      R_ohm=float(serial_entry["sense_resistor_ohm"]),
                      T0_C=float(meta["reference_temperature_C"]), g_local_m_s2=g_local,
                      gamma=g_local / G_N,
                      range_V=float(meta["stand"]["uncertainty"]["voltmeter_range_V"]))


@dataclass(frozen=True)
class Ingested:
    """The parsed files of one serial and every reason found reading them.

    ``tumble`` lists ((mount, setpoint_C), cycles, reasons) of every run found,
    sorted; ``cycles`` is empty when a file of the run was refused (its
    reasons given).  ``reasons_before`` (folders, equipment, programme) and
    ``reasons_after`` (stability, thermal) frame the runs' reasons, so that a
    rejection lists them in archive order.
    """

    input_hashes: dict
    tumble: tuple
    launches: tuple
    ramp: dict | None
    reasons_before: tuple
    reasons_after: tuple


def ingest_serial(lot_dir, meta, cond, cfg):
    """Step 1: list, read and validate every file of one serial (:mod:`accelcal.ingest`).

    Raises :class:`~accelcal.ingest.InputError` at once for a serial name or
    folder that must not be used (never let a bad name become a path); every
    other problem is a reason of the result.
    """
    serial, T0, range_V = cond.serial, cond.T0_C, cond.range_V
    why = archive.serial_name_problem(serial)
    if why is not None:
        raise InputError([reason("lot.yaml", None, why)])
    inp = SerialInputs(lot_dir, serial)
    why = archive.serial_folder_problem(lot_dir, serial)
    if why is not None:
        raise InputError([reason(serial, None, why)])
    reasons = ingest.serial_folder_reasons(archive.list_dir(inp.root), serial)
    ing = cfg["ingest"]
    # equipment out of calibration blocks the certificate; report it with the rest
    reasons += archive.equipment_overdue(meta, lot_dir)
    found, more = discover_runs(inp)
    reasons += more
    reasons += check_programme(found, cfg, inp, T0)
    runs = sorted(found.items())
    files = iter(_read_files(inp, [p for _, paths in runs for p in paths], ingest.read_cycles))
    tumble = []
    for key, paths in runs:
        cycles, bad, ok = [], [], True
        for _ in paths:
            try:
                raw, rel, table = _opened(next(files))
                cycles.append(ingest.parse_cycle(raw, rel, ing, range_V, table=table))
            except InputError as e:
                bad += e.reasons
                ok = False
        tumble.append((key, tuple(cycles) if ok else (), tuple(bad)))
    after, launches = launch_files(inp, cfg, cond)
    ramp = None
    more, rp = ingest.thermal_reasons(inp.root / "thermal", inp.rel(inp.root / "thermal"))
    after += more
    if rp is not None:
        try:
            ramp = ingest.parse_record(inp.read(rp), inp.rel(rp), range_V)
        except InputError as e:
            after += e.reasons
    return Ingested(input_hashes=dict(inp.hashes), tumble=tuple(tumble),
                    launches=tuple(launches), ramp=ramp, reasons_before=tuple(reasons),
                    reasons_after=tuple(after))


def _read_files(inp, paths, reader):
    """Read (and hash) ``paths`` in order, then convert their tables in one pass.

    ``reader`` is :func:`accelcal.ingest.read_cycles` or ``read_records`` (the
    same values as file by file).  Returns, per path, (raw, rel, table), or the
    InputError of a file that could not be read (see :func:`_opened`).
    """
    reads = []
    for p in paths:
        try:
            reads.append((inp.read(p), inp.rel(p)))
        except InputError as e:
            reads.append(e)
    tables = iter(reader([r for r in reads if not isinstance(r, InputError)]))
    return [r if isinstance(r, InputError) else (*r, next(tables)) for r in reads]


def _opened(item):
    """(raw, rel, table) of a :func:`_read_files` item; raises the item if it is an error."""
    if isinstance(item, InputError):
        raise item
    return item


def launch_files(inp, cfg, cond):
    """Stability launches of a serial: (reasons, parsed launches in launch order)."""
    serial = cond.serial
    reasons, launches = [], []
    sdir = inp.root / "stability"
    lfiles = {}
    kind, _ = archive.lstat_kind(sdir)
    if kind == "folder":
        lfiles, more = ingest.run_files(archive.list_dir(sdir), inp.rel(sdir),
                                        ingest.LAUNCH_FILE, "launch<n>.csv")
        lfiles = {n: sdir / name for n, name in lfiles.items()}
        reasons += more
    elif kind is not None:
        reasons.append(reason(inp.rel(sdir), None,
                              f"stability {archive.refusal(kind, 'a folder')}"))
    if len(lfiles) < cfg["programme"]["min_launches"]:
        reasons.append(reason(f"{serial}/stability", None, f"{len(lfiles)} stability launches, "
                              f"{cfg['programme']['min_launches']} required"))
    gaps = [n for n in range(1, max(lfiles, default=0) + 1) if n not in lfiles]
    if gaps:
        reasons.append(reason(f"{serial}/stability", None, "stability file(s) "
                              + ", ".join(f"launch{n}.csv" for n in gaps) + " missing "
                              "(launches count from 1 without gaps)"))
    for item in _read_files(inp, [lfiles[n] for n in sorted(lfiles)], ingest.read_records):
        try:
            raw, rel, table = _opened(item)
            launches.append(ingest.parse_record(raw, rel, cond.range_V, table=table))
        except InputError as e:
            reasons += e.reasons
    reasons += ingest.launch_reasons(launches, cond.T0_C, cfg["ingest"]["max_setpoint_offset_C"])
    return reasons, launches


def solve_runs(tumble, cond, cfg):
    """Step 2: solve every tumble run whose files parsed and check it is plausible.

    Returns
    -------
    (runs, reasons, notes, flags)
        Solved runs (:func:`solve_run`) in archive order; the reasons of the
        runs (their files' reasons first, then the setpoint and value checks);
        settling notes and ``settling`` flags.
    """
    ing = cfg["ingest"]
    runs, reasons, notes, flags = [], [], [], []
    for (mount, sp), cycles, bad in tumble:
        reasons += bad
        if not cycles:       # a file of the run was refused (or the run has none)
            continue
        r = solve_run(mount, sp, cycles, cond.R_ohm, cond.gamma)
        rel = f"{cond.serial}/tumble/{mount}/T{sp:+d}"
        # a temperature drift inside the run is corrected (below) and judged by its
        # effect on the result after the uncertainty evaluation (finish_flags): no
        # rejection for a span of raw readings, which one bad reading trips (issue 11)
        if abs(r["temperature_C"] - sp) > ing["max_setpoint_offset_C"]:
            reasons.append(reason(rel, None, f"run tumble/{mount}/T{sp:+d} was measured at "
                                  f"{r['temperature_C']:.2f} degC, not near its setpoint "
                                  f"(limit {ing['max_setpoint_offset_C']} degC): wrong folder "
                                  "or chamber fault?"))
            continue
        reasons += physics_checks(r, cfg, rel, parts=("values",))
        act = "trimmed" if ing.get("settle_action", "flag") == "trim" else "flagged"
        for f, st, j in r["unsettled"]:
            notes.append(f"{f}: {st} position {j} had not settled (trend above "
                         f"{ing['settle_threshold_V']:g} V); {act}")
        flags += settling_flags(r["unsettled"], ing["settle_threshold_V"], act)
        runs.append(r)
    return runs, reasons, notes, flags


def reference_run_reasons(runs, cond):
    """Reasons when no tumble run was made at the reference temperature (none when one was)."""
    if any(abs(r["setpoint_C"] - cond.T0_C) < 0.5 for r in runs):
        return []
    return [reason(cond.serial, None, "no tumble run at the reference temperature")]


def residual_reasons(runs, cond, cfg):
    """Step 4's check: runs whose drift-corrected position means do not fit eq. 1."""
    return [x for r in runs for x in physics_checks(
        r, cfg, f"{cond.serial}/tumble/{r['mount']}/T{r['setpoint_C']:+d}",
        parts=("residual",))]


def coefficients_at_T0(tm):
    """Step 3's results: results.json entries of the coefficients at T0 and the slopes.

    The ratios are the fitted quantities; the mA coefficients at T0 are their
    products with K1(T0), so K0/K1 = k0 etc. hold exactly at T0.
    """
    at = {k: float(h["value_at_T0"]) for k, h in tm.items()}
    K1 = at["K1"]
    coeffs = {"K1": entry("K1", K1)}
    for big, small in (("K0", "k0"), ("K2", "k2"), ("K3", "k3"), ("MO", "deltaO"),
                       ("MP", "deltaP"), ("MiP", "deltaIP")):
        v = at.get(small)
        absent = series.absent_reason(small)
        coeffs[small] = entry(small, v, absent)
        coeffs[big] = entry(big, None if v is None else v * K1, absent)
    for name, k1, k2, scale in (("k0", "lambdaT1", "lambdaT2", 1.0),
                                ("K1", "betaT1", "betaT2", 1e6 / K1),
                                ("deltaO", "gammaOT1", "gammaOT2", 1.0),
                                ("deltaP", "gammaPT1", "gammaPT2", 1.0)):
        h = tm.get(name)
        absent = series.absent_reason(name) or "not tested"
        for key, side, field in ((k1, "above", "slope_above"), (k2, "below", "slope_below")):
            if h is None:
                coeffs[key] = entry(key, None, absent)
            elif side == "above" and h["n_above"] == 0 or side == "below" and h["n_below"] == 0:
                coeffs[key] = entry(key, None, f"no tumble run {side} the reference temperature")
            else:
                coeffs[key] = entry(key, float(h[field]) * scale)
    return coeffs


def stroke_components(runs, cond, K1, cfg):
    """Step 5a: k1 (ppm) and p (g), the random components of the runs at T0 (entries).

    k1 = tP x the std of the cycles' K1 about each T0 run's mean (relative, pooled
    over the T0 runs: the item's scale-factor instability, run to run, issue 23);
    p = tP x the reading-to-reading noise, in g with K1(T0)
    (:func:`accelcal.random_components.t0_statistics`).  The scatter between single
    strokes, a figure of the stand, is :func:`stroke_scatter`.
    """
    from .random_components import t0_statistics

    tP = cfg["random"]["tP"]
    st = t0_statistics(runs, cond.T0_C, cond.R_ohm)
    return {"k1": entry("k1", tP * st["k1_sigma"] * 1e6),
            "p": entry("p", tP * st["noise_mA"] / K1)}


def stability_step(launches, cond, K1, tm, cfg):
    """Step 5b: the stability launches in g at T0 and their random components (eq. 3).

    Returns
    -------
    (stab, launches_g, T0_correction_g)
        :func:`accelcal.stability.random_components` result, the launches as
        (time_s, bias_g, temp_C) and the per-launch correction to T0 (g).
    """
    from . import stability

    to_g, corr = launches_at_T0(launches, cond.R_ohm, K1, tm["k0"], cond.T0_C)
    return stability.random_components(to_g, cfg["random"]), to_g, corr


def hysteresis_step(ramp, cond, tm, cfg):
    """Step 6: temperature hysteresis of the bias from the thermal ramp.

    Returns (hysteresis result or None, results.json entry of hT).  The bias is
    in g with the temperature model of K1 at each reading's temperature.
    """
    from . import hysteresis

    if ramp is None:
        return None, entry("hT", None, "no thermal ramp (thermal/ramp.csv) in the archive")
    h1 = tm["K1"]
    K1_T = temperature.hinge_eval(ramp["temp_C"] - cond.T0_C, h1["value_at_T0"],
                                  h1["slope_above"], h1["slope_below"])
    hyst = hysteresis.hysteresis(ramp["time_s"], ramp["voltage_V"] / cond.R_ohm * 1e3 / K1_T,
                                 ramp["temp_C"], cond.T0_C, cfg["hysteresis"])
    return hyst, hyst["entry"]
