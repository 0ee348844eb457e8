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

from . import ingest, model, temperature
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
    """One coefficient entry of results.json."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return {"value": None, "unit": COEFF_UNITS[key], "U": None, "k": None,
                "reason": reason_text or "not determined"}
    e = {"value": float(value), "unit": COEFF_UNITS[key],
         "U": None if U is None else float(U), "k": None if k is None else float(k)}
    if reason_text:
        e["note"] = reason_text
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

    def read(self, p):
        raw = Path(p).read_bytes()
        self.hashes[self.rel(p)] = hashlib.sha256(raw).hexdigest()
        return raw


def discover_runs(inp, cfg, T0):
    """Tumble runs present: {(mount, setpoint): [cycle paths]} and reasons for bad names."""
    runs, reasons = {}, []
    tdir = inp.root / "tumble"
    if not tdir.is_dir():
        return runs, [reason(inp.rel(tdir), None, "no tumble folder")]
    for mdir in sorted(tdir.iterdir()):
        if mdir.name not in ("OA", "PA"):
            reasons.append(reason(inp.rel(mdir), None, f"unknown mount folder '{mdir.name}' "
                                  "(expected OA or PA)"))
            continue
        for sdir in sorted(mdir.iterdir()):
            m = ingest.SETPOINT_DIR.match(sdir.name)
            if not m or not sdir.is_dir():
                reasons.append(reason(inp.rel(sdir), None, f"'{sdir.name}' is not a setpoint "
                                      "folder like T+20 or T-40"))
                continue
            cyc = {}
            for f in sorted(sdir.iterdir()):
                cm = ingest.CYCLE_FILE.match(f.name)
                if cm:
                    cyc[int(cm.group(1))] = f
            runs[(mdir.name, int(m.group(1)))] = [cyc[c] for c in sorted(cyc)]
    return runs, reasons


def check_programme(runs, cfg, inp, T0):
    """Reasons for missing runs of the required test programme."""
    prog = cfg["programme"]
    reasons = []
    mounts_present = sorted({m for m, _ in runs})
    for mount in ("OA", "PA"):
        required = mount in prog["required_mounts"]
        if not required and mount not in mounts_present:
            continue  # optional mount wholly absent: "not tested"
        for sp in sorted(set(prog["setpoints_C"]) | {int(round(T0))}):
            key = (mount, sp)
            rel = f"{inp.serial}/tumble/{mount}/T{sp:+d}"
            if key not in runs:
                reasons.append(reason(rel, None, f"missing run tumble/{mount}/T{sp:+d} "
                                      "required by the test programme"))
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
                   for k in ("n_overload", "n_out_of_range", "n_spikes")},
        "unsettled": [(cd.file, s, j) for cd in cycles for s in ("FS", "BS")
                      for j in cd.strokes[s].unsettled],
        "files": [cd.file for cd in cycles],
    }


def physics_checks(run, cfg, rel):
    """Reasons a line operator understands, for a run whose solution is implausible."""
    s = cfg["sanity"]
    c = run["lsq"]["coeffs"]
    K1 = float(c["K1"])
    out = []
    where = f"tumble/{run['mount']}/T{run['setpoint_C']:+d}"
    if K1 < 0:
        out.append(reason(rel, None, f"{where}: negative scale factor K1 = {K1:.4g} mA/g - "
                          "is the accelerometer mounted reversed (IA down in position 1)?"))
        return out
    lo, hi = s["K1_mA_per_g"]
    if not lo <= K1 <= hi:
        out.append(reason(rel, None, f"{where}: scale factor K1 = {K1:.4g} mA/g is far outside "
                          f"the plausible range {lo}..{hi} mA/g (wrong sense resistor or "
                          "wiring?)"))
        return out
    k0 = float(c["K0"]) / K1
    if abs(k0) > s["abs_k0_g"]:
        out.append(reason(rel, None, f"{where}: bias {k0 * 1e3:.3g} mg is far outside the "
                          f"plausible range (|k0| <= {s['abs_k0_g'] * 1e3:g} mg)"))
    rms_g = float(run["lsq"]["rms_residual_mA"]) / K1
    if rms_g > s["max_residual_g"]:
        out.append(reason(rel, None, f"{where}: the model residual is {rms_g * 1e6:.0f} ug rms, "
                          f"far above the stand noise (limit {s['max_residual_g'] * 1e6:.0f} "
                          "ug): a position slipped or readings belong to another attitude"))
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
    inp = SerialInputs(lot_dir, serial)
    if not inp.root.is_dir():
        raise InputError([reason(serial, None, f"no data folder {serial}/ for a serial listed "
                                 "in lot.yaml")])
    found, reasons = discover_runs(inp, cfg, T0)
    reasons += check_programme(found, cfg, inp, T0)
    runs = []
    for (mount, sp), paths in sorted(found.items()):
        cycles, bad = [], False
        for p in paths:
            try:
                cycles.append(ingest.parse_cycle(inp.read(p), inp.rel(p), cfg["ingest"],
                                                 range_V))
            except InputError as e:
                reasons += e.reasons
                bad = True
        if bad or not cycles:
            continue
        r = solve_run(mount, sp, cycles, R, gamma)
        rel = f"{serial}/tumble/{mount}/T{sp:+d}"
        span = r["temp_max_C"] - r["temp_min_C"]
        if span > cfg["ingest"]["max_temp_span_C"]:
            reasons.append(reason(rel, None, f"temperature not stable in run tumble/{mount}/"
                                  f"T{sp:+d}: {span:.2f} degC between coldest and warmest "
                                  f"reading (limit {cfg['ingest']['max_temp_span_C']} degC)"))
            continue
        if abs(r["temperature_C"] - sp) > cfg["ingest"]["max_setpoint_offset_C"]:
            reasons.append(reason(rel, None, f"run tumble/{mount}/T{sp:+d} was measured at "
                                  f"{r['temperature_C']:.2f} degC, not near its setpoint"))
            continue
        reasons += physics_checks(r, cfg, rel)
        runs.append(r)
    # stability launches
    launches = []
    sdir = inp.root / "stability"
    lfiles = {}
    if sdir.is_dir():
        for f in sdir.iterdir():
            m = ingest.LAUNCH_FILE.match(f.name)
            if m:
                lfiles[int(m.group(1))] = f
    if len(lfiles) < cfg["programme"]["min_launches"]:
        reasons.append(reason(f"{serial}/stability", None, f"{len(lfiles)} stability launches, "
                              f"{cfg['programme']['min_launches']} required"))
    for n in sorted(lfiles):
        try:
            launches.append(ingest.parse_record(inp.read(lfiles[n]), inp.rel(lfiles[n]), range_V))
        except InputError as e:
            reasons += e.reasons
    ramp = None
    rp = inp.root / "thermal" / "ramp.csv"
    if rp.is_file():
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
            "n_strokes": int(r["Y_mA"].shape[0]),
            "excluded_readings": r["counts"],
        })
    results = {
        "format_version": 1,
        "lot": meta["lot"], "serial": serial, "product": meta["product"],
        "reference_temperature_C": T0, "g_local_m_s2": g_local,
        "coefficients": {k: coeffs[k] for k in COEFF_UNITS if k in coeffs},
        "per_temperature": per_t,
    }
    if stab.get("allan"):
        results["allan"] = stab["allan"]
    return {"results": results, "runs": runs, "tmodels": tm, "stability": stab,
            "hysteresis": hyst, "inputs": inp, "launches_g": to_g, "gamma": gamma,
            "R_ohm": R}
