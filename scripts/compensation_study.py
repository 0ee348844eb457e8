"""Validation of the compensation (issue 24): compensated a_i against the truth.

Simulates independent serials (``accelcal.simulate``: hysteresis acting on the
tumble runs, curved temperature response, cross-axis terms, the validation
study's stand errors), runs the science in-process (measure -> evaluate, the
results.json ``compensation`` block) and, at random points of the tested
domain, compares :func:`accelcal.compensate.compensate` with the true
acceleration: the fraction of points within 2u of the truth, and the median 2u
beside the ideal U(k0) (+) 2 u(hysteresis in use).  docs/validation-study.md,
"The compensation".

    .venv/bin/python scripts/compensation_study.py --serials 40 --points 2000

Points: a static attitude in 1 g (a random direction, |a| = g_local/g_n, so
a_i, a_p, a_o all vary), a temperature uniform over the tested range and the
bias's state in the hysteresis loop uniform in [-1, 1] (``--two-point``: on a
branch, +-1).  The true current is the simulator's model with every term
(curvature, cross-axis quadratics, the loop) at that point.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from accelcal import compensate as cp
from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.ingest.csv_tables import InputError
from accelcal.run.serial import evaluate, measure

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _validation_study():
    """scripts/validation_study.py as a module (its scenarios and stand-error draws), loaded
    once per process."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "validation_study", Path(__file__).resolve().parent / "validation_study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


#: Scenarios: name -> (validation-study scenario, truth changes, stand changes, config
#: changes).  "main" is the validation study's main scenario (five setpoints, cross-axis
#: terms, mild curvature, hysteresis in the runs, drift and lag, a 34401A, stand errors
#: drawn within the lot.yaml limits); "no_hysteresis" the same without any hysteresis (no
#: ramp, none in the runs, none in use); "linear" also without curvature and with the
#: product type's curvature term off in the configuration: the covariance propagation alone
#: against the truth; "type_curvature" as "main" with each serial's curvature drawn from the
#: configured characterisation (the population the curvature term is stated for), the run
#: order unknown (the worst branch pattern in U); "history_known" the validation study's
#: (the chamber path, every file with started_utc: the runs corrected by branch) with the
#: cross-axis terms and the type's curvature: the target case of issue 24 item 3.
NO_HYST = {"ramp": False, "hysteresis_in_runs": False}
NO_CURVATURE = {"temperature_curvature": {"k0_g_per_degC2": 0.0, "K1_ppm_per_degC2": 0.0,
                                          "deltaO_rad_per_degC2": 0.0,
                                          "deltaP_rad_per_degC2": 0.0}}
SCENARIOS = {
    "main": ("main", {}, {}, {}),
    "no_hysteresis": ("main", {"hT_g": 0.0}, NO_HYST, {}),
    "linear": ("main", {"hT_g": 0.0, "betaT_curv_ppm_per_degC2": 0.0,
                        "lambdaT_curv_g_per_degC2": 0.0}, NO_HYST, NO_CURVATURE),
    "type_curvature": ("main", {"curvature": "type"}, {}, {}),
    "history_known": ("history_known", {"curvature": "type", "cross": True}, {}, {}),
}

#: the simulator's curvature keys and the characterisation's (uncertainty.temperature_curvature)
CURVATURE_KEYS = {"betaT_curv_ppm_per_degC2": "K1_ppm_per_degC2",
                  "lambdaT_curv_g_per_degC2": "k0_g_per_degC2"}


def study_config(scenario):
    """The configuration a scenario calibrates with (config/config.yaml and its changes).

    Parameters
    ----------
    scenario : str
        A key of :data:`SCENARIOS`.

    Returns
    -------
    dict
        The configuration.
    """
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["uncertainty"] = {**cfg["uncertainty"], **SCENARIOS[scenario][3]}
    return cfg


def draw_case(scenario, seed, quick=False):
    """Truth extensions and stand of one serial (the validation study's draws).

    Parameters
    ----------
    scenario : str
        A key of :data:`SCENARIOS`.
    seed : int
    quick : bool
        The validation study's short long launch (tests).

    Returns
    -------
    (truth, stand) : dict, dict
        For :func:`accelcal.simulate.write_lot`.
    """
    base, tr_change, st_change, _ = SCENARIOS[scenario]
    truth, stand = _validation_study().draw_case(base, seed, quick)
    truth = {**truth, **tr_change}
    if truth.pop("cross", False):
        truth.update(_validation_study().cross_axis_truth(np.random.default_rng([seed, 2402])))
    if truth.pop("curvature", None) == "type":
        # a serial of the product type: its curvature a normal draw of the stated
        # standard uncertainty (what the model term claims to cover)
        c = study_config(scenario)["uncertainty"]["temperature_curvature"]
        rng = np.random.default_rng([seed, 2401])
        for sim_key, cfg_key in CURVATURE_KEYS.items():
            truth[sim_key] = float(rng.normal(0.0, float(c.get(cfg_key, 0.0))))
    return truth, {**stand, **st_change}


def true_current(truth, stand, a_i, a_p, a_o, T_C, state):
    """The simulator's output current at a general attitude, every term on.

    Parameters
    ----------
    truth : dict
        Simulator truth of the serial.
    stand : dict
        The stand (``reference_temperature_C``).
    a_i, a_p, a_o : ndarray (N,)
        Accelerations along IA, PA, OA, g.
    T_C : ndarray (N,)
        Temperature, degC.
    state : ndarray (N,)
        State in the hysteresis loop, -1 .. 1 (bias state * hT/2).

    Returns
    -------
    ndarray (N,)
        Current, mA.
    """
    T0 = stand["reference_temperature_C"]
    out = np.empty_like(a_i)
    for i in range(a_i.size):   # coefficients_at is scalar in T
        oa = simulate.coefficients_at(truth, float(T_C[i]), T0, "OA")
        pa = simulate.coefficients_at(truth, float(T_C[i]), T0, "PA")
        a, p, o = a_i[i], a_p[i], a_o[i]
        y = oa["K0"] + oa["K1"] * a + oa["K2"] * a * a + oa["K3"] * a ** 3
        y += oa["M"] * p + pa["M"] * o + oa["MiP"] * a * p
        y += oa.get("Kcc", 0.0) * p * p + oa.get("Kicc", 0.0) * a * p * p
        y += pa.get("Kcc", 0.0) * o * o + pa.get("Kicc", 0.0) * a * o * o
        y += 0.5 * truth["hT_g"] * state[i] * oa["K1"]     # the loop, as in the runs
        out[i] = y
    return out


def run_case(args):
    """One serial: simulate, calibrate, compensate random points.

    Parameters
    ----------
    args : tuple
        (scenario, index, seed, points, state, quick); ``state`` the bias's state in the
        hysteresis loop at the points: True (on a branch, +-1), False (uniform in
        [-1, 1]) or "centre" (at the loop's centre, and u without the hysteresis in use:
        the calibration alone, its run corrections included); an optional seventh item
        ``fixed_mc`` (True: one Monte Carlo batch, the coverage does not rest on the
        adaptive stopping rule).

    Returns
    -------
    dict
        z = error/u and 2u per point, the ideal, U(k0), u_h; or ``rejected``.
    """
    scenario, i, seed, n_points, state_kind, quick, *fixed_mc = args
    cfg = study_config(scenario)
    if fixed_mc and fixed_mc[0]:
        cfg["uncertainty"]["mc_adaptive"] = False
    rng = np.random.default_rng([seed, 24])
    truth_ext, stand = draw_case(scenario, seed, quick)
    work = Path(tempfile.mkdtemp(prefix="accelcal-comp-"))
    try:
        truths = simulate.write_lot(work, "LCMP", 1, seed=seed, truth=truth_ext, stand=stand,
                                    serial_prefix=f"C{scenario[:2].upper()}{i:04d}-")
        tr = next(iter(truths.values()))
        meta = lot_reader.load_lot(work / "LCMP")
        try:
            rec = measure(work / "LCMP", meta, meta["serials"][0], cfg)
            res = evaluate(rec, meta, cfg, "study", "0" * 64).results
        except InputError as e:
            return {"i": i, "rejected": [r["message"] for r in e.reasons]}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    st = {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **stand}
    gamma = st["g_local_m_s2"] / simulate.G_N_M_S2
    comp = res["compensation"]
    v = rng.normal(size=(n_points, 3))
    v *= gamma / np.linalg.norm(v, axis=1, keepdims=True)
    T = rng.uniform(*comp["temperature_range_C"], n_points)
    if state_kind == "centre":
        state = np.zeros(n_points)
    elif state_kind:
        state = rng.choice([-1.0, 1.0], n_points)
    else:
        state = rng.uniform(-1.0, 1.0, n_points)
    current = true_current(tr, st, v[:, 0], v[:, 1], v[:, 2], T, state)
    u_h = comp["hysteresis_in_use"]["u_g"]
    if u_h is None:                        # no ramp: the truth has no hysteresis either
        u_h = 0.0
        assert tr["hT_g"] == 0.0
    if state_kind == "centre":             # the calibration alone
        u_h = 0.0
    a, u = cp.compensate(res, current, T, v[:, 1], v[:, 2], hysteresis_u_g=u_h)
    err = a - v[:, 0]
    k0 = res["coefficients"]["k0"]
    ideal = math.hypot(k0["U"], 2.0 * u_h)
    # where the ideal applies: near T0 (within 5 degC) and near 0 g on IA
    near = (np.abs(T - comp["reference_temperature_C"]) < 5.0) & (np.abs(v[:, 0]) < 0.3)
    return {"i": i, "z": (err / u).tolist(), "two_u": (2 * u).tolist(), "ideal": ideal,
            "two_u_near": (2 * u[near]).tolist(), "U_k0": k0["U"], "u_h": u_h}


def summarise(rows):
    """Coverage within 2u, the z statistics, median 2u and the ideal.

    Parameters
    ----------
    rows : list of dict
        :func:`run_case` results.

    Returns
    -------
    dict
        Figures over every point of every serial (µg where named _ug).
    """
    ok = [r for r in rows if "z" in r]
    z = np.concatenate([r["z"] for r in ok])
    two_u = np.concatenate([r["two_u"] for r in ok])
    per = [float(np.mean(np.abs(r["z"]) <= 2.0)) for r in ok]
    return {"serials": len(ok), "rejected": len(rows) - len(ok), "points": int(z.size),
            "coverage_2u": float(np.mean(np.abs(z) <= 2.0)),
            "coverage_2u_serial_min": float(min(per)), "coverage_2u_serial_max": float(max(per)),
            "mean_z": float(np.mean(z)), "sd_z": float(np.std(z)),
            "median_2u_ug": float(np.median(two_u) * 1e6),
            "median_2u_near_T0_0g_ug": float(np.median(np.concatenate(
                [r["two_u_near"] for r in ok])) * 1e6),
            "median_ideal_ug": float(np.median([r["ideal"] for r in ok]) * 1e6),
            "median_U_k0_ug": float(np.median([r["U_k0"] for r in ok]) * 1e6),
            "median_2u_hyst_ug": float(np.median([2 * r["u_h"] for r in ok]) * 1e6)}


def study(scenario="main", n_serials=40, n_points=2000, seed=2424, workers=2, state=False,
          quick=False, fixed_mc=False):
    """Run the study.

    Parameters
    ----------
    scenario : str
    n_serials, n_points, seed, workers : int
    state : bool or str
        The bias's state in the loop at the points (:func:`run_case`): True on a branch,
        False uniform in it, "centre" at its centre with u without the hysteresis in use.
    quick : bool
    fixed_mc : bool
        One Monte Carlo batch per serial.

    Returns
    -------
    (summary, rows) : dict, list of dict
    """
    tasks = [(scenario, i, seed * 1009 + i, n_points, state, quick, fixed_mc)
             for i in range(n_serials)]
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, 2)) as pool:
            rows = pool.map(run_case, tasks, chunksize=2)
    else:
        rows = [run_case(t) for t in tasks]
    return summarise(rows), rows


def main(argv=None):
    """Command line (module docstring).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    None
        Prints the summary as JSON.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="main", choices=sorted(SCENARIOS))
    ap.add_argument("--serials", type=int, default=40)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=2424)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="1 h long launch (tests)")
    ap.add_argument("--two-point", action="store_true",
                    help="bias on a branch of the loop (+-hT/2), not anywhere within it")
    ap.add_argument("--fixed-mc", action="store_true",
                    help="one Monte Carlo batch per serial (the coverage does not rest on "
                         "the adaptive stopping rule)")
    ap.add_argument("--centre", action="store_true",
                    help="bias at the loop's centre and u without the hysteresis in use: "
                         "the calibration alone")
    a = ap.parse_args(argv)
    state = "centre" if a.centre else a.two_point
    t = time.time()
    summary, _ = study(a.scenario, a.serials, a.points, a.seed, a.workers, state,
                       a.quick, a.fixed_mc)
    summary.update(scenario=a.scenario, state=state, seed=a.seed,
                   fixed_mc=a.fixed_mc,
                   wall_s=round(time.time() - t, 1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
