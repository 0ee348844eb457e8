"""The tumble runs of a serial: discovery, programme check, eq. 1 solve, physics checks,
temperature fits and the drift correction.  Pure functions, no writing; accelerations
in g (g_n = 9.80665 m/s^2), currents in mA, temperatures in degC.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..archive import safe_fs
from ..ingest import folder_rules, stand_files
from ..ingest.csv_tables import InputError, reason
from . import model, series, temperature

G_N = model.G_N_M_S2


class SerialInputs:
    """Lists and reads the files of one serial; records sha256 of each read."""

    def __init__(self, lot_dir, serial):
        self.lot_dir = Path(lot_dir)
        self.serial = serial
        self.root = self.lot_dir / serial
        self.hashes = {}

    def rel(self, p):
        """Path of ``p`` relative to the lot folder, as reasons name files.

        Parameters
        ----------
        p : path
            A path inside the lot folder.

        Returns
        -------
        str
            POSIX relative path.
        """
        return Path(p).relative_to(self.lot_dir).as_posix()

    #: largest input file read, bytes (a stand file is a few MB; anything far larger is not one)
    max_file_bytes = safe_fs.MAX_FILE_BYTES

    def read(self, p):
        """Bytes of ``p`` (regular files only, at most ``max_file_bytes``); raises InputError.

        :func:`accelcal.archive.safe_fs.read_regular`: never follows a link, never opens a
        FIFO, socket or device, the size is checked before reading.

        Returns
        -------
        bytes
            The file's content (its sha256 recorded in ``hashes``).

        Parameters
        ----------
        p : path
            A file inside the serial's folder.
        """
        try:
            raw = safe_fs.read_regular(p, self.max_file_bytes)
        except safe_fs.Refused as e:
            raise InputError([reason(self.rel(p), None, f"{Path(p).name} {e}")]) from e
        self.hashes[self.rel(p)] = hashlib.sha256(raw).hexdigest()
        return raw


def discover_runs(inp):
    """Tumble runs present in the serial's folder.

    Parameters
    ----------
    inp : SerialInputs
        The serial's folder.

    Returns
    -------
    (runs, reasons)
        ``runs`` maps (mount, setpoint in degC) to the cycle files in cycle
        order; ``reasons`` lists badly named folders and files, entries that
        are not folders / regular files (:func:`accelcal.ingest.folder_rules.run_files`,
        :func:`~accelcal.ingest.folder_rules.setpoint_dir_problem`)
        and gaps in the cycle numbering (cycle files count from 1 without gaps).
    """
    runs, reasons = {}, []
    tdir = inp.root / "tumble"
    kind, _ = safe_fs.lstat_kind(tdir)
    if kind != "folder":
        return runs, [reason(inp.rel(tdir), None, "no tumble folder: no tumble run was "
                             "recorded for this serial" if kind is None else
                             f"tumble {safe_fs.refusal(kind, 'a folder')}")]
    for mname, mkind in safe_fs.list_dir(tdir):
        mdir = tdir / mname
        if mname not in ("OA", "PA") or mkind != "folder":
            reasons.append(reason(inp.rel(mdir), None, f"'{mname}' "
                                  + (safe_fs.refusal(mkind, "a mount folder")
                                     if mname in ("OA", "PA") else
                                     "is an unknown mount folder (expected OA or PA)")))
            continue
        for sname, skind in safe_fs.list_dir(mdir):
            sdir = mdir / sname
            m = stand_files.SETPOINT_DIR.match(sname)
            if not m or skind != "folder":
                reasons.append(reason(inp.rel(sdir), None, folder_rules.setpoint_dir_problem(
                    sname, skind)))
                continue
            cyc, more = folder_rules.run_files(safe_fs.list_dir(sdir), inp.rel(sdir),
                                         stand_files.CYCLE_FILE, "cycle<c>.csv")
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
    ends of the operating range.

    Returns
    -------
    list of int
        Setpoints, whole degC, sorted.

    Parameters
    ----------
    cfg : dict
        Configuration (config/config.yaml).
    T0 : float
        Reference temperature, degC.
    """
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

    Returns
    -------
    list of dict
        Reasons (file, line, message) for every missing run or cycle.

    Parameters
    ----------
    runs : dict
        {(mount, setpoint degC): cycle files} (:func:`discover_runs`).
    cfg : dict
        Configuration (config/config.yaml).
    inp : SerialInputs
        The serial's folder.
    T0 : float
        Reference temperature, degC.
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

    Parameters
    ----------
    cycles : list of accelcal.ingest.stand_files.CycleData
        The run's cycle files, in cycle order.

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
    """A copy of ``run`` solved again from position means ``Y`` (n_strokes, 9) mA.

    Parameters
    ----------
    run : dict
        A solved run.
    Y : ndarray, shape (n_strokes, 9)
        Position means, mA.
    gamma : float
        g_local / g_n.

    Returns
    -------
    dict
        The run with ``Y_mA``, ``lsq``, ``cf`` and ``per_stroke`` of ``Y``.
    """
    return {**run, "Y_mA": Y, "lsq": model.solve_lsq(Y, gamma, run["mount"]),
            "cf": model.solve_closed_form(Y, gamma, run["mount"]),
            "per_stroke": model.solve_per_stroke(Y, gamma, run["mount"])}


def solve_run(mount, setpoint, cycles, R_ohm, gamma):
    """Solve one tumble run (all cycles and strokes together).

    Parameters
    ----------
    mount : {"OA", "PA"}
        The run's mount.
    setpoint : int
        Chamber setpoint, degC.
    cycles : list of accelcal.ingest.stand_files.CycleData
        The run's cycle files, in cycle order (position means in V).
    R_ohm : float
        Sense resistor, ohm.
    gamma : float
        g_local / g_n.

    Returns
    -------
    dict
        The solved run: position means ``Y_mA`` (mA), eq. 1 least-squares ``lsq`` and
        closed-form ``cf`` solutions, per-stroke coefficients, temperatures (degC), block
        temperatures and drift rate (degC/s), noise (mA), counts and files.
    """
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

    Returns
    -------
    list of dict
        Reasons (file, line, message); empty when the run is plausible.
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
    """Hinge fit of every series of :data:`accelcal.science.series.SERIES` that has runs.

    Parameters
    ----------
    runs : list of dict
        Solved runs (:func:`accelcal.science.tumble_runs.solve_run`).
    T0 : float
        Reference temperature, degC.

    Returns
    -------
    dict
        {name: :func:`accelcal.science.temperature.hinge_fit` result with ``dT_C``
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

    Parameters
    ----------
    runs : list of dict
        Solved runs (:func:`solve_run`).
    tm : dict
        Hinge fits (:func:`temperature_models`; K1 in mA/g, k0 in g).
    T0 : float
        Reference temperature, degC.
    gamma : float
        g_local / g_n.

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
