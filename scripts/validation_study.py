"""Validation study (issue 11): the pipeline on simulated data richer than its own model.

Simulates serials with every simulator extension of ``accelcal.simulate``
(cross-axis terms, curved temperature response, hysteresis in the tumble runs,
temperature drift and lag inside runs, voltmeter offset and gain, a 34401A-type
voltmeter, dividing-head angle errors shared by all runs, five setpoints, stand
errors drawn within the lot.yaml limits), runs the science in-process
(ingest -> solve -> uncertainty -> conformity, no certificate, no Snakemake) and
reports per coefficient the bias (absolute and in units of u), the coverage of U
(or of the coverage interval) and how often each quality flag fires, per
scenario.  Method and the definition of "truth": docs/validation-study.md.

    .venv/bin/python scripts/validation_study.py                 # 200 + 8 x 30 serials
    .venv/bin/python scripts/validation_study.py --serials 20 --flag-serials 0 --quick

Writes the report (markdown tables) to stdout and, with ``--json``, every
figure to a file.  Deterministic for a given ``--seed``.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import shutil
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import yaml

from accelcal import simulate, simulate_truth
from accelcal.archive import lot_reader
from accelcal.ingest.csv_tables import InputError
from accelcal.run.serial import evaluate, measure
from accelcal.science import model
from accelcal.uncertainty import random_components as rcomp

ROOT = Path(__file__).resolve().parents[1]

ARCSEC = math.pi / 648000.0

#: lot.yaml stand.uncertainty of the simulated stand: a 34401A (10 V range, 1 year:
#: 0.0035 % of reading + 0.0005 % of range), the head stated as an angle, the new fields.
LOT_U = {"head_angle_arcsec": 2.0, "voltmeter_pct_of_reading": 0.0035,
         "voltmeter_pct_of_range": 0.0005, "voltmeter_range_V": 10, "temperature_C": 0.1,
         "item_temperature_C": 0.3, "fixture_alignment_rad": 1.0e-4, "level_arcsec": 2.0,
         **{k: v for k, v in (
             # stated calibrations (issue 23) of the simulated stand: its resistor error is
             # within the 0.01 ohm resolution term, it has no temperature coefficient and
             # no non-linearity (scenario "bipolar" adds one)
             ("sense_resistor_ohm", 0.0), ("sense_resistor_tempco_ppm_per_C", 0.0),
             ("sense_resistor_in_chamber", False),
             ("voltmeter_linearity_pct_of_range", 0.0))}}
#: the same without any stated calibration (scenario "stated_missing")
LOT_U_UNSTATED = {k: v for k, v in LOT_U.items() if k not in (
    "sense_resistor_ohm", "sense_resistor_tempco_ppm_per_C", "sense_resistor_in_chamber",
    "voltmeter_linearity_pct_of_range", "item_temperature_C", "fixture_alignment_rad")}

FIVE = [-40, -10, 20, 50, 80]
THREE = [-40, 20, 80]
LAUNCHES_6H = [600, 600, 600, 600, 21600]

#: Scenarios: name -> (description, truth extensions, stand extensions, flags that
#: should fire).  "main" is the coverage study; the others isolate one effect each so
#: that every flag is seen on data that should and should not trigger it.
SCENARIOS = {
    "main": ("everything on at typical sizes: five setpoints, cross-axis Kpp/Kipp "
             "(Koo/Kioo), mild curvature, hysteresis in the runs, 0.3 degC/h drift and 60 s "
             "lag, 34401A, stand errors within the lot.yaml limits",
             {"cross": True, "betaT_curv_ppm_per_degC2": 0.005,
              "lambdaT_curv_g_per_degC2": 2e-9},
             {"setpoints_C": FIVE, "hysteresis_in_runs": True, "run_drift_C_per_h": 0.3,
              "thermal_lag_s": 60.0},
             ()),
    "linear3": ("eq. 1 truth, three setpoints, no drift, no hysteresis in the runs; stand "
                "errors within the limits", {}, {"setpoints_C": THREE},
                ("temperature_model_unchecked",)),
    "linear5": ("as linear3 with five setpoints", {}, {"setpoints_C": FIVE}, ()),
    "curved5": ("five setpoints, strongly curved response (0.1 ppm/degC^2 on K1, "
                "5e-8 g/degC^2 on k0)",
                {"betaT_curv_ppm_per_degC2": 0.1, "lambdaT_curv_g_per_degC2": 5e-8},
                {"setpoints_C": FIVE}, ("temperature_model_lack_of_fit",)),
    "curved5_strong": ("five setpoints, curvature 0.5 ppm/degC^2 on K1 and 2e-7 g/degC^2 on "
                       "k0 (1800 ppm and 720 ug at +-60 degC)",
                       {"betaT_curv_ppm_per_degC2": 0.5, "lambdaT_curv_g_per_degC2": 2e-7},
                       {"setpoints_C": FIVE}, ("temperature_model_lack_of_fit",)),
    "drift": ("five setpoints, chamber drifting 5 degC/h inside every run (2.3 degC over a "
              "run), 120 s lag: betaT*r*lag = 77 ppm, between U(K1)/3 and U(K1)", {},
              {"setpoints_C": FIVE, "run_drift_C_per_h": 5.0, "thermal_lag_s": 120.0},
              ("temperature_drift",)),
    "drift_reject": ("five setpoints, 10 degC/h inside every run, 120 s lag: betaT*r*lag = "
                     "150 ppm, above U(K1) (runs to be rejected)", {},
                     {"setpoints_C": FIVE, "run_drift_C_per_h": 10.0, "thermal_lag_s": 120.0},
                     ("temperature_drift",)),
    "short_launch": ("five setpoints, longest stability launch 1 h (drift horizon 6 h)", {},
                     {"setpoints_C": FIVE, "launches_s": [600, 600, 600, 600, 3600]},
                     ("drift_extrapolated",)),
    "settling": ("five setpoints, a 60 ug transient (tau 5 s) at the start of every "
                 "position block", {}, {"setpoints_C": FIVE, "settling_g": 60e-6,
                                        "settling_tau_s": 5.0},
                 ("settling",)),
    # issue 23 (lotyaml helper): a lot.yaml without the stated calibrations, certified
    # under the default policy with the assumed limits (the stand's errors are the usual)
    "stated_missing": ("three setpoints; lot.yaml states none of the stated calibrations "
                       "(resistor limit and tempco, g_local limit, fixture, item temperature, "
                       "non-linearity, certificates): the policy's assumed limits, flagged",
                       {}, {"setpoints_C": THREE, "stated_calibrations": False,
                            "lot_unstated": True},
                       ("stand_limit_assumed", "temperature_model_unchecked")),
    # issue 23: a bipolar voltmeter error, the reading term differing between polarities
    # and an integral non-linearity, both drawn within the stated limits
    "bipolar": ("three setpoints; the voltmeter's reading term differs between positive "
                "and negative readings (+-0.0035 %) and it has a non-linearity "
                "(+-0.0002 % of the 10 V range), both stated", {},
                {"setpoints_C": THREE, "draw_bipolar": True},
                ("temperature_model_unchecked",)),
}

#: Issue 23 (thermal history, thermal lag): the chamber path T0 first (the T0 run of mount
#: OA on neither branch), up, down; the ramp at two rates (the lag is estimated from it).
HISTORY_PATH = [20, 50, 80, -10, -40]
HISTORY = {"setpoints_C": FIVE, "hysteresis_in_runs": True, "setpoint_order": HISTORY_PATH,
           "ramp_rates_C_per_min": [1.0, 0.5]}
SCENARIOS.update({
    "history_known": ("five setpoints, hysteresis acting on the runs by branch, every file "
                      "with started_utc (the order known: runs corrected by -+hT/2), ramp at "
                      "1 and 0.5 degC/min", {}, {**HISTORY, "started_utc": True}, ()),
    "history_unknown": ("as history_known (the same chamber path and branches), the files "
                        "without started_utc: the worst branch pattern in U", {},
                        {**HISTORY, "history_order": "path"}, ()),
    "thermal_lag": ("as history_known with the item lagging the chamber sensor by 120 s "
                    "(a fake loop of ~100..160 ug on the ramp): the lag estimated from the "
                    "ramp's two rates and removed", {},
                    {**HISTORY, "started_utc": True, "thermal_lag_s": 120.0}, ()),
})
#: scenarios whose truth includes hT (the simulator's saturated loop width)
HT_SCENARIOS = ("history_known", "history_unknown", "thermal_lag")

KNOWN_FLAGS = ("temperature_drift", "temperature_model_lack_of_fit",
               "temperature_model_unchecked", "drift_extrapolated", "settling",
               "stand_limit_assumed")


def load_config():
    """The pipeline's configuration.

    Returns
    -------
    dict
        config/config.yaml.
    """
    return yaml.safe_load((ROOT / "config" / "config.yaml").read_text())


def cross_axis_truth(rng):
    """Cross-axis coupling of a pendulous accelerometer, tens of ug/g^2 (IEEE 1293 range).

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    dict
        Simulator truth keys Kpp_g_per_g2, Kipp_g_per_g3 (mount OA), Koo_g_per_g2,
        Kioo_g_per_g3 (mount PA): g/g^2 and g/g^3.
    """
    return {"Kpp_g_per_g2": float(rng.normal(0, 30e-6)),
            "Kipp_g_per_g3": float(rng.normal(0, 20e-6)),
            "Koo_g_per_g2": float(rng.normal(0, 30e-6)),
            "Kioo_g_per_g3": float(rng.normal(0, 20e-6))}


def draw_case(scenario, seed, quick=False):
    """Truth and stand of one simulated serial (stand errors drawn within LOT_U).

    Parameters
    ----------
    scenario : str
        A scenario of the study.
    seed : int
        The case's seed.
    quick : bool
        Shorter launches (a quick run).

    Returns
    -------
    (dict, dict)
        Truth and stand of the serial.
    """
    _, tr_ext, st_ext, _ = SCENARIOS[scenario]
    rng = np.random.default_rng([seed, 11])
    truth = {k: v for k, v in tr_ext.items() if k != "cross"}
    if tr_ext.get("cross"):
        truth.update(cross_axis_truth(rng))
    u = LOT_U
    q = 1e-6                                      # 34401A, 6.5 digits on the 10 V range
    stand = {
        "launches_s": LAUNCHES_6H,
        "head_angle_errors_rad": (rng.uniform(-1, 1, 8) * u["head_angle_arcsec"]
                                  * ARCSEC).tolist(),
        "level_limit_rad": u["level_arcsec"] * ARCSEC,
        "fixture_errors_rad": {m: float(rng.uniform(-1, 1) * u["fixture_alignment_rad"])
                               for m in ("OA", "PA")},
        "voltmeter_offset_V": float(rng.uniform(-1, 1) * u["voltmeter_pct_of_range"] / 100
                                    * u["voltmeter_range_V"]),
        "voltmeter_gain": float(rng.uniform(-1, 1) * u["voltmeter_pct_of_reading"] / 100),
        "voltmeter_resolution_V": q,
        "item_offset_limit_C": u["item_temperature_C"],
        "sense_resistor_error_ohm": float(rng.uniform(-0.005, 0.005)),
        "g_local_error_m_s2": float(rng.uniform(-5e-5, 5e-5)),
        "lot_uncertainty": {**u, "resolution_V": q},
        "g_local_uncertainty_m_s2": 5e-5,         # the limit g_local_error is drawn in
        **st_ext,
    }
    if stand.get("history_order") == "path":   # the chamber path, files without started_utc
        stand["history_order"] = simulate.history_events(
            {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **stand, "history_order": None})
    if stand.pop("lot_unstated", False):
        stand["lot_uncertainty"] = {**LOT_U_UNSTATED, "resolution_V": q}
    if stand.pop("draw_bipolar", False):
        L = 0.0002 / 100 * u["voltmeter_range_V"]
        stand["voltmeter_polarity_gain"] = float(rng.uniform(-1, 1)
                                                 * u["voltmeter_pct_of_reading"] / 100)
        stand["voltmeter_linearity_V"] = float(rng.uniform(-1, 1) * L)
        stand["lot_uncertainty"] = {**u, "resolution_V": q,
                                    "voltmeter_linearity_pct_of_range": 0.0002}
    sps = stand.get("setpoints_C", simulate.DEFAULT_STAND["setpoints_C"])
    stand["temp_sensor_errors_C"] = {sp: float(rng.uniform(-1, 1) * u["temperature_C"])
                                     for sp in sps}
    if quick:   # the test's small version: shorter long launch, no ramp
        stand["launches_s"] = [600, 600, 600, 600, 3600] if scenario != "short_launch" \
            else stand["launches_s"]
    return truth, stand


def random_truth(truth, stand, cfg, R_ohm):
    """True values of the random components the simulator's model defines.

    Parameters
    ----------
    truth : dict
        The serial's simulator truth.
    stand : dict
        Its stand settings.
    cfg : dict
        Configuration (``random``).
    R_ohm : float
        Sense resistor, ohm.

    Returns
    -------
    dict
        {component: true value} in results.json units (g, ppm, g/h).
    """
    st = {**simulate.DEFAULT_STAND, **stand}
    tP = cfg["random"]["tP"]
    T = float(min(st["launches_s"]))              # launch means over the shortest launch
    s, tau = truth["fluct_sigma_g"], truth["fluct_tau_s"]
    var_gm = s * s * 2 * tau / T * (1 - tau / T * (1 - math.exp(-T / tau)))
    K1 = truth["K1_mA_per_g"]
    q_g = st.get("voltmeter_resolution_V", 0.0) / R_ohm * 1e3 / K1
    out = {"k0L": tP * math.sqrt(truth["sigmaL_g"] ** 2 + var_gm
                                 + st["noise_g"] ** 2 * st["launch_rate_Hz"] / T),
           "p": tP * math.sqrt(st["noise_g"] ** 2 + q_g ** 2 / 12.0),
           "gammaD": truth["gammaD_g_per_h"],
           "k0D": abs(truth["gammaD_g_per_h"]) * cfg["random"]["horizon_h"]}
    # k1 (issue 23): tP x std of one cycle's K1 (the mean of its FS and BS strokes, each
    # with the random head angle and the readout noise); the simulated item has no
    # scale-factor instability of its own, so this is what the cycles' scatter estimates
    gamma = st["g_local_m_s2"] / model.G_N_M_S2
    w = np.linalg.pinv(model.design_matrix(gamma, "OA"))[1]
    th = model.position_angles_rad()
    var = np.sum(w ** 2 * ((K1 * st["noise_g"]) ** 2 / st["readings_per_position"]
                           + (K1 * gamma * np.sin(th) * st["head_error_rad"]) ** 2))
    out["k1"] = tP * math.sqrt(var / 2.0) / K1 * 1e6
    return out


def run_case(args):
    """Simulate, process and score one serial; returns a small dict (picklable).

    Parameters
    ----------
    args : tuple
        (scenario, index, seed, quick[, fixed_mc]).

    Returns
    -------
    dict
        Scores of the case (errors against the truth, flags), or its rejection.
    """
    scenario, i, seed, quick, *rest = args
    cfg = load_config()
    if rest and rest[0]:   # --fixed-mc: one batch of mc_draws (the coverage of U does not
        cfg["uncertainty"]["mc_adaptive"] = False   # rest on the adaptive stopping rule)
    truth_ext, stand = draw_case(scenario, seed, quick)
    work = Path(tempfile.mkdtemp(prefix="accelcal-val-"))
    try:
        # a serial name of its own: independent Monte Carlo streams (seeded by the name)
        truths = simulate.write_lot(work, "LVAL", 1, seed=seed, truth=truth_ext, stand=stand,
                                    serial_prefix=f"V{scenario[:2].upper()}{i:04d}-")
        serial, tr = next(iter(truths.items()))
        meta = lot_reader.load_lot(work / "LVAL")
        entry = meta["serials"][0]
        try:   # data faults: in the solve, or a drift beyond U once U is known
            out = measure(work / "LVAL", meta, entry, cfg)
            res = evaluate(out, meta, cfg, "validation", "0" * 64).results
        except InputError as e:
            return {"scenario": scenario, "i": i, "rejected": [r["message"] for r in e.reasons]}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    st_full = {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **stand}
    t = simulate_truth.reported_truth(tr, st_full)
    t.update(random_truth(tr, st_full, cfg, tr["sense_resistor_ohm"]))
    if scenario in HT_SCENARIOS:
        t["hT"] = tr["hT_g"]
    rows = {}
    for k, e in res["coefficients"].items():
        if k not in t or e.get("value") is None:
            continue
        err = e["value"] - t[k]
        U, iv = e.get("U"), e.get("coverage_interval")
        if U is not None:
            covered = abs(err) <= U
            u = U / e["k"]
        elif iv:
            covered = iv[0] <= t[k] <= iv[1]
            u = (iv[1] - iv[0]) / 4.0             # for the bias in units of u only
        else:
            continue
        rows[k] = {"err": err, "u": u, "covered": bool(covered), "truth": t[k],
                   "k": e.get("k")}
    flags = [f.get("code") for f in res.get("quality_flags", []) or []]
    return {"scenario": scenario, "i": i, "rows": rows, "flags": flags,
            "notes": len(out.notes)}


def aggregate(results):
    """Per scenario: coefficient statistics and flag rates.

    Parameters
    ----------
    results : list of dict
        :func:`run_case` results.

    Returns
    -------
    dict
        {scenario: statistics of each coefficient (bias, spread, coverage) and flag rates}.
    """
    by = {}
    for r in results:
        by.setdefault(r["scenario"], []).append(r)
    out = {}
    for sc, rs in by.items():
        ok = [r for r in rs if "rows" in r]
        rej = Counter(m.split(":")[0][:60] for r in rs if "rejected" in r
                      for m in r["rejected"][:1])
        coef = {}
        keys = sorted({k for r in ok for k in r["rows"]})
        for k in keys:
            e = np.array([r["rows"][k]["err"] for r in ok if k in r["rows"]])
            u = np.array([r["rows"][k]["u"] for r in ok if k in r["rows"]])
            cov = np.array([r["rows"][k]["covered"] for r in ok if k in r["rows"]])
            ks = [r["rows"][k].get("k") for r in ok if k in r["rows"]]
            ks = [x for x in ks if x is not None]
            n = e.size
            coef[k] = {"n": n, "bias": float(e.mean()),
                       "bias_se": float(e.std(ddof=1) / math.sqrt(n)) if n > 1 else None,
                       "bias_in_u": float(e.mean() / np.mean(u)),
                       "rms_err": float(np.sqrt(np.mean(e ** 2))),
                       "mean_u": float(np.mean(u)), "coverage": float(cov.mean()),
                       "interval": k in rcomp.ASYMMETRIC,
                       # the coverage factor U/u the pipeline used (issue 11: from each
                       # coefficient's Monte Carlo distribution, not always 2)
                       "mean_k": float(np.mean(ks)) if ks else None}
        fl = Counter(c for r in ok for c in set(r["flags"]))
        out[sc] = {"n": len(rs), "accepted": len(ok), "rejected": len(rs) - len(ok),
                   # today's form of `settling`: a note ("had not settled ... flagged")
                   "with_notes": sum(1 for r in ok if r.get("notes")) / max(len(ok), 1),
                   "rejection_reasons": dict(rej), "coefficients": coef,
                   "flags": {c: fl.get(c, 0) / max(len(ok), 1)
                             for c in sorted(set(KNOWN_FLAGS) | set(fl))},
                   "expected_flags": list(SCENARIOS[sc][3])}
    return out


def markdown(agg, meta):
    """The study's report in Markdown (:func:`validation_report.markdown`).

    Parameters
    ----------
    agg : dict
        :func:`aggregate` result.
    meta : dict
        Study settings (serials, seed, commit).

    Returns
    -------
    str
        The report (Markdown).
    """
    return _report().markdown(agg, meta, SCENARIOS, HT_SCENARIOS)


@functools.cache
def _report():
    """scripts/validation_report.py as a module (this file is loaded by path too), loaded
    once per process."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "validation_report", Path(__file__).resolve().parent / "validation_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def commit_id():
    """The checkout's commit, for the study's header.

    Returns
    -------
    str
        ``git rev-parse --short HEAD``, or "unknown".
    """
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def study(n_main=200, n_flag=30, seed=2026, workers=2, quick=False, scenarios=None,
          fixed_mc=False):
    """Run the study; returns (aggregate, per-serial results).

    Parameters
    ----------
    n_main : int
        Serials of the main scenario.
    n_flag : int
        Serials of each flag scenario.
    seed : int
        Seed of the study.
    workers : int
        Processes.
    quick : bool
        Shorter launches.
    scenarios : list of str, optional
        Only these scenarios.
    fixed_mc : bool
        One Monte Carlo batch of mc_draws per serial instead of the adaptive procedure.

    Returns
    -------
    (dict, list of dict)
        :func:`aggregate` result and the per-serial results.
    """
    tasks = []
    for sc in scenarios or SCENARIOS:
        n = n_main if sc == "main" else n_flag
        tasks += [(sc, i, seed * 100003 + 1000 * list(SCENARIOS).index(sc) + i, quick,
                   fixed_mc) for i in range(n)]
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, 2)) as pool:
            results = pool.map(run_case, tasks, chunksize=4)
    else:
        results = [run_case(t) for t in tasks]
    return aggregate(results), results


def main(argv=None):
    """Command line: run the study, print the Markdown report, write the JSON.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--serials", type=int, default=200, help="serials of the main scenario")
    ap.add_argument("--flag-serials", type=int, default=30, help="serials per flag scenario")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--workers", type=int, default=2, help="processes (at most 2)")
    ap.add_argument("--quick", action="store_true", help="1 h long launch (tests)")
    ap.add_argument("--fixed-mc", action="store_true",
                    help="one Monte Carlo batch of mc_draws per serial instead of the "
                         "adaptive procedure (a shorter run; stated in the report)")
    ap.add_argument("--json", help="write every figure to this file")
    ap.add_argument("--scenarios", nargs="+", choices=list(SCENARIOS),
                    help="only these scenarios (default: all)")
    ap.add_argument("--from-json", help="print the report of a saved --json run (no rerun)")
    a = ap.parse_args(argv)
    if a.from_json:
        saved = json.loads(Path(a.from_json).read_text())
        print(markdown(saved["scenarios"], saved["meta"]))
        return
    t = time.time()
    scen = ["main"] + ([s for s in SCENARIOS if s != "main"] if a.flag_serials > 0 else [])
    if a.scenarios:
        scen = a.scenarios
    agg, _ = study(a.serials, a.flag_serials, a.seed, min(a.workers, 2), a.quick, scen,
                   a.fixed_mc)
    meta = {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit_id(),
            "seed": a.seed, "wall_s": time.time() - t, "workers": min(a.workers, 2),
            "mc": "one batch of mc_draws per serial (--fixed-mc)" if a.fixed_mc
            else "adaptive (JCGM 101 7.9)", "quick": a.quick}
    print(markdown(agg, meta))
    if a.json:
        Path(a.json).write_text(json.dumps({"meta": meta, "scenarios": agg}, indent=1))


if __name__ == "__main__":
    main()
