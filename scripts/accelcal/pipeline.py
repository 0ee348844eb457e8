"""Per-serial orchestration: archive files -> results dict (pure, no writing).

``process_serial`` reads the files of one serial, validates them, solves every
tumble run, fits the temperature models and the random components and returns
the content of results.json plus what the certificate needs.  All problems
raise :class:`~accelcal.ingest.InputError` with every reason found.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from . import archive, ingest, model, temperature
from .ingest import InputError, reason

G_N = model.G_N_M_S2

COEFF_UNITS = {
    "K0": "mA", "K1": "mA/g", "K2": "mA/g^2", "K3": "mA/g^3", "MO": "mA/g", "MP": "mA/g",
    "MiP": "mA/g^2", "k0": "g", "k2": "g/g^2", "k3": "g/g^3", "deltaO": "rad", "deltaP": "rad",
    "deltaIP": "g/g^2", "lambdaT1": "g/degC", "lambdaT2": "g/degC", "betaT1": "ppm/degC",
    "betaT2": "ppm/degC", "gammaOT1": "rad/degC", "gammaOT2": "rad/degC",
    "gammaPT1": "rad/degC", "gammaPT2": "rad/degC", "hT": "g", "k0L": "g", "gammaD": "g/h",
    "k0D": "g", "k0F": "g", "k0_random": "g", "k1": "ppm", "p": "g", "bias_instability": "g",
}


def entry(key, value, reason_text=None, U=None, k=None):
    """One coefficient entry of results.json.

    ``reason_text`` is used only when ``value`` is missing (null with reason).
    """
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return {"value": None, "unit": COEFF_UNITS[key], "U": None, "k": None,
                "reason": reason_text or "not determined"}
    e = {"value": float(value), "unit": COEFF_UNITS[key],
         "U": None if U is None else float(U), "k": None if k is None else float(k)}
    return e


def config_sha256(cfg):
    """sha256 of the canonical JSON of the configuration."""
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()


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
            raise InputError([reason(self.rel(p), None, f"{Path(p).name} {e}")])
        self.hashes[self.rel(p)] = hashlib.sha256(raw).hexdigest()
        return raw


def discover_runs(inp, cfg, T0):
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
    noise_V = np.sqrt(np.nanmean([cd.strokes[s].noise_V ** 2 for cd in cycles
                                  for s in ("FS", "BS")]))
    n_read = np.array([cd.strokes[s].n_used for cd in cycles for s in ("FS", "BS")])
    T = np.array([cd.temp_mean_C for cd in cycles])
    return {
        "mount": mount, "setpoint_C": setpoint,
        "temperature_C": float(T.mean()),
        "temp_min_C": float(min(cd.temp_min_C for cd in cycles)),
        "temp_max_C": float(max(cd.temp_max_C for cd in cycles)),
        "Y_mA": Y, "lsq": lsq, "cf": cf, "per_stroke": per_stroke,
        "noise_mA": float(noise_V / R_ohm * 1e3), "n_readings": n_read,
        "counts": {k: int(sum(getattr(cd.strokes[s], k) for cd in cycles for s in ("FS", "BS")))
                   for k in ("n_overload", "n_out_of_range", "n_spikes", "n_trimmed")},
        "unsettled": [(cd.file, s, j) for cd in cycles for s in ("FS", "BS")
                      for j in cd.strokes[s].unsettled],
        "files": [cd.file for cd in cycles],
    }


def physics_checks(run, cfg, rel):
    """Reasons a line operator understands, for a run whose solution is implausible.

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
    if abs(k0) > s["abs_k0_g"]:
        out.append(reason(rel, None, f"{where}: bias {k0 * 1e3:.3g} mg is far outside the "
                          f"plausible range (|k0| <= {s['abs_k0_g'] * 1e3:g} mg): wrong "
                          "voltmeter zero or a damaged accelerometer?"))
    for key, lim_key, unit, scale, label in (
            ("K2", "abs_k2_g_per_g2", "ug/g^2", 1e6, "second-order nonlinearity k2"),
            ("K3", "abs_k3_g_per_g3", "ug/g^3", 1e6, "third-order nonlinearity k3"),
            ("M", "abs_delta_rad", "mrad", 1e3, "base-plane error (cross-axis) delta")):
        lim = s.get(lim_key)
        if lim is None or key not in c:
            continue
        val = float(c[key]) / K1
        if not abs(val) <= lim:
            out.append(reason(rel, None, f"{where}: {label} = {val * scale:.4g} {unit} is far "
                              f"outside the plausible range (|value| <= {lim * scale:g} {unit}):"
                              " check the mounting of the accelerometer on the fixture and "
                              "the dividing-head positions"))
    rms_g = float(run["lsq"]["rms_residual_mA"]) / K1
    if not rms_g <= s["max_residual_g"]:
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
    """Hinge fits of every coefficient; returns (values at T0, slopes, fit details)."""
    det = {}

    def fit(name, sel, f):
        rs = [r for r in runs if sel(r)]
        if not rs:
            return None
        dT = np.array([r["temperature_C"] - T0 for r in rs])
        y = np.array([f(r) for r in rs])
        h = temperature.hinge_fit(dT, y)
        h["dT_C"] = dT
        h["y"] = y
        h["runs"] = [(r["mount"], r["setpoint_C"]) for r in rs]
        det[name] = h
        return h

    c = lambda r: r["lsq"]["coeffs"]  # noqa: E731
    allr = lambda r: True  # noqa: E731
    oa = lambda r: r["mount"] == "OA"  # noqa: E731
    pa = lambda r: r["mount"] == "PA"  # noqa: E731
    for k in ("K0", "K1", "K2", "K3"):
        fit(k, allr, lambda r, k=k: c(r)[k])
    fit("MO", oa, lambda r: c(r)["M"])
    fit("MiP", oa, lambda r: c(r)["MiP"])
    fit("MP", pa, lambda r: c(r)["M"])
    fit("k0", allr, lambda r: c(r)["K0"] / c(r)["K1"])
    fit("deltaO", oa, lambda r: c(r)["M"] / c(r)["K1"])
    fit("deltaP", pa, lambda r: c(r)["M"] / c(r)["K1"])
    return det


def run_key(r):
    return f"{r['mount']}/T{r['setpoint_C']:+d}"


def process_serial(lot_dir, meta, serial_entry, cfg):
    """Compute everything for one serial.

    Parameters
    ----------
    lot_dir : path
    meta : dict
        Validated lot.yaml (see :func:`accelcal.archive.load_lot`).
    serial_entry : dict
        The serial's item of ``meta['serials']``.
    cfg : dict
        Pipeline configuration.

    Returns
    -------
    dict
        ``results`` (results.json content without certificate id and
        provenance software fields), ``runs``, ``tmodels``, ``stability``,
        ``hysteresis``, ``inputs`` (SerialInputs) for the certificate.

    Raises
    ------
    InputError
        With every reason found for this serial.
    """
    from . import hysteresis, stability

    serial = serial_entry["serial"]
    R = float(serial_entry["sense_resistor_ohm"])
    T0 = float(meta["reference_temperature_C"])
    g_local = float(meta["stand"]["g_local_m_s2"])
    gamma = g_local / G_N
    range_V = float(meta["stand"]["uncertainty"]["voltmeter_range_V"])
    why = archive.serial_name_problem(serial)
    if why is not None:
        # never let a bad name become a path
        raise InputError([reason("lot.yaml", None, why)])
    inp = SerialInputs(lot_dir, serial)
    kind, _ = archive.lstat_kind(inp.root)
    if kind != "folder":
        raise InputError([reason(serial, None, f"no data folder {serial}/ for a serial listed "
                                 "in lot.yaml" if kind is None else f"the data folder "
                                 f"{serial}/ {archive.refusal(kind, 'a folder')}")])
    reasons = ingest.serial_folder_reasons(archive.list_dir(inp.root), serial)
    ing = cfg["ingest"]
    # equipment out of calibration blocks the certificate; report it with the rest
    reasons += archive.equipment_overdue(meta, lot_dir)
    found, more = discover_runs(inp, cfg, T0)
    reasons += more
    reasons += check_programme(found, cfg, inp, T0)
    runs, notes = [], []
    for (mount, sp), paths in sorted(found.items()):
        cycles, bad = [], False
        for p in paths:
            try:
                cycles.append(ingest.parse_cycle(inp.read(p), inp.rel(p), ing, range_V))
            except InputError as e:
                reasons += e.reasons
                bad = True
        if bad or not cycles:
            continue
        r = solve_run(mount, sp, cycles, R, gamma)
        rel = f"{serial}/tumble/{mount}/T{sp:+d}"
        span = r["temp_max_C"] - r["temp_min_C"]
        if span > ing["max_temp_span_C"]:
            cold = min(cycles, key=lambda cd: cd.temp_min_C)
            warm = max(cycles, key=lambda cd: cd.temp_max_C)
            reasons.append(reason(rel, None, f"temperature not stable in run tumble/{mount}/"
                                  f"T{sp:+d}: {span:.2f} degC between the coldest reading "
                                  f"({cold.temp_min_C:.2f} degC, {cold.file}) and the warmest "
                                  f"({warm.temp_max_C:.2f} degC, {warm.file}); limit "
                                  f"{ing['max_temp_span_C']} degC. Let the chamber settle "
                                  "and repeat the run"))
            continue
        if abs(r["temperature_C"] - sp) > ing["max_setpoint_offset_C"]:
            reasons.append(reason(rel, None, f"run tumble/{mount}/T{sp:+d} was measured at "
                                  f"{r['temperature_C']:.2f} degC, not near its setpoint "
                                  f"(limit {ing['max_setpoint_offset_C']} degC): wrong folder "
                                  "or chamber fault?"))
            continue
        reasons += physics_checks(r, cfg, rel)
        r["counts"]["n_unsettled_blocks"] = len(r["unsettled"])
        for f, st, j in r["unsettled"]:
            act = "trimmed" if ing.get("settle_action", "flag") == "trim" else "flagged"
            notes.append(f"{f}: {st} position {j} had not settled (trend above "
                         f"{ing['settle_threshold_V']:g} V); {act}")
        runs.append(r)
    # stability launches
    launches = []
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
    for n in sorted(lfiles):
        try:
            launches.append(ingest.parse_record(inp.read(lfiles[n]), inp.rel(lfiles[n]), range_V))
        except InputError as e:
            reasons += e.reasons
    reasons += ingest.launch_reasons(launches, T0, ing["max_setpoint_offset_C"])
    ramp = None
    more, rp = ingest.thermal_reasons(inp.root / "thermal", inp.rel(inp.root / "thermal"))
    reasons += more
    if rp is not None:
        try:
            ramp = ingest.parse_record(inp.read(rp), inp.rel(rp), range_V)
        except InputError as e:
            reasons += e.reasons
    if reasons:
        raise InputError(reasons)
    if not any(abs(r["setpoint_C"] - T0) < 0.5 for r in runs):
        raise InputError([reason(serial, None, "no tumble run at the reference temperature")])

    # temperature models and values at T0
    tm = temperature_models(runs, T0)
    at = {k: float(h["value_at_T0"]) for k, h in tm.items()}
    K1 = at["K1"]
    coeffs = {}
    for k in ("K0", "K1", "K2", "K3", "MO", "MP", "MiP"):
        if k in at:
            coeffs[k] = entry(k, at[k])
        else:
            coeffs[k] = entry(k, None, f"mount {'PA' if k == 'MP' else 'OA'} not tested")
    coeffs["k0"] = entry("k0", at["K0"] / K1)
    coeffs["k2"] = entry("k2", at["K2"] / K1)
    coeffs["k3"] = entry("k3", at["K3"] / K1)
    coeffs["deltaO"] = entry("deltaO", at["MO"] / K1 if "MO" in at else None, "mount OA not tested")
    coeffs["deltaP"] = entry("deltaP", at["MP"] / K1 if "MP" in at else None, "mount PA not tested")
    coeffs["deltaIP"] = entry("deltaIP", at["MiP"] / K1 if "MiP" in at else None,
                              "mount OA not tested")

    def slopes(name, k1, k2, scale=1.0, absent="not tested"):
        h = tm.get(name)
        for key, side, field in ((k1, "above", "slope_above"), (k2, "below", "slope_below")):
            if h is None:
                coeffs[key] = entry(key, None, absent)
            elif side == "above" and h["n_above"] == 0 or side == "below" and h["n_below"] == 0:
                coeffs[key] = entry(key, None, f"no tumble run {side} the reference temperature")
            else:
                coeffs[key] = entry(key, float(h[field]) * scale)

    slopes("k0", "lambdaT1", "lambdaT2")
    slopes("K1", "betaT1", "betaT2", scale=1e6 / K1)
    slopes("deltaO", "gammaOT1", "gammaOT2", absent="mount OA not tested")
    slopes("deltaP", "gammaPT1", "gammaPT2", absent="mount PA not tested")

    # random components at T0
    tP = cfg["random"]["tP"]
    t0_runs = [r for r in runs if abs(r["setpoint_C"] - T0) < 0.5]
    dev = np.concatenate([(r["per_stroke"]["K1"] - r["per_stroke"]["K1"].mean())
                          / r["per_stroke"]["K1"].mean() for r in t0_runs])
    ndof = sum(len(r["per_stroke"]["K1"]) - 1 for r in t0_runs)
    sigma_k1 = float(np.sqrt(np.sum(dev**2) / ndof)) if ndof > 0 else float("nan")
    coeffs["k1"] = entry("k1", tP * sigma_k1 * 1e6)
    noise_g = float(np.sqrt(np.mean([r["noise_mA"] ** 2 for r in t0_runs]))) / K1
    coeffs["p"] = entry("p", tP * noise_g)
    to_g = [(L["time_s"], L["voltage_V"] / R * 1e3 / K1, L["temp_C"]) for L in launches]
    stab = stability.random_components(to_g, cfg["random"])
    for k, v in stab["coefficients"].items():
        coeffs[k] = v
    hyst = None
    if ramp is None:
        coeffs["hT"] = entry("hT", None, "no thermal ramp (thermal/ramp.csv) in the archive")
    else:
        # bias in g with the temperature model of K1 at each reading's temperature
        h1 = tm["K1"]
        K1_T = temperature.hinge_eval(ramp["temp_C"] - T0, h1["value_at_T0"],
                                      h1["slope_above"], h1["slope_below"])
        hyst = hysteresis.hysteresis(ramp["time_s"], ramp["voltage_V"] / R * 1e3 / K1_T,
                                     ramp["temp_C"], T0, cfg["hysteresis"])
        coeffs["hT"] = hyst["entry"]

    per_t = []
    for r in runs:
        c = r["lsq"]["coeffs"]
        per_t.append({
            "mount": r["mount"], "setpoint_C": int(r["setpoint_C"]),
            "temperature_C": round(r["temperature_C"], 6),
            **{k: float(c[k]) for k in ("K0", "K1", "K2", "K3", "M")},
            "MiP": float(c["MiP"]) if "MiP" in c else None,
            "closed_form_minus_lsq": {k: float(r["cf"][k] - c[k]) for k in c},
            "rms_residual_mA": float(r["lsq"]["rms_residual_mA"]),
            # mean residual of each position J = 1..9 over the strokes (model adequacy)
            "position_residuals_mA": [float(x) for x in r["lsq"]["residuals_mA"].mean(axis=0)],
            "n_strokes": int(r["Y_mA"].shape[0]),
            "excluded_readings": r["counts"],
        })
    results = {
        "format_version": 1,
        "lot": meta["lot"], "serial": serial, "product": meta["product"],
        "reference_temperature_C": T0, "g_local_m_s2": g_local,
        "coefficients": {k: coeffs[k] for k in COEFF_UNITS if k in coeffs},
        "per_temperature": per_t,
        # hinge fits with their residuals, so a non-hinge T dependence is visible
        "temperature_models": temperature.model_summary(tm),
    }
    # byte-identical data files (a copy error on the stand): flagged, see docs/validation.md
    same = archive.identical_data_flags(lot_dir, meta, serial)
    results.setdefault("quality_flags", []).extend(same)
    notes += [f["message"] for f in same]
    if stab.get("allan"):
        results["allan"] = stab["allan"]
    det = stab.get("details") or {}
    if det.get("launch_means_g") is not None:
        # behind k0L = tP * std(launch means): plotted on earlier certificates, kept here
        results["stability_launches"] = {
            "launch_means_g": [float(x) for x in det["launch_means_g"]],
            "launch_window_s": (None if det.get("launch_window_s") is None
                                else float(det["launch_window_s"])),
            "longest_launch": int(det["longest_launch"]) + 1,   # 1-based, as printed
        }
    return {"results": results, "runs": runs, "tmodels": tm, "stability": stab,
            "hysteresis": hyst, "inputs": inp, "launches_g": to_g, "gamma": gamma,
            "R_ohm": R, "notes": notes}
