"""Uncertainty evaluation (issue 4): Monte Carlo over the solve, GUM cross-check, coverage.

The coverage tests simulate position means directly (fast) with a stand whose
errors follow exactly the model the budget assumes; the budget must then
cover the truth about 95 % of the time at k = 2 without inflating u beyond
the spread of the actual errors.
"""
import copy
import math

import jsonschema
import numpy as np
import pytest
from _contracts import spec_schema  # noqa: E402
from _shared import production_config

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.issuance import formatting
from accelcal.run.serial import evaluate, measure
from accelcal.science import model
from accelcal.uncertainty import budget_sources as bsrc
from accelcal.uncertainty import evaluation as unc
from accelcal.uncertainty import mc_problem
from accelcal.uncertainty import propagation as prop
from accelcal.uncertainty import random_components as rcomp

ROOT = __file__.rsplit("/tests/", 1)[0]
CFG = production_config()
FAST_STAND = {"launches_s": [300, 300, 300, 1800], "ramp": False}
T0 = 20.0
DEMO_U = {"acceleration_setting_g": 2e-5, "voltmeter_pct_of_range": 0.003,
          "voltmeter_range_V": 10, "temperature_C": 0.1, "level_arcsec": 2}
#: The stated calibrations (issue 23) of a stand that has none of these errors (the
#: stand of simulate_runs): stated as zero, so that the policy assumes nothing.
NO_STATED = {"sense_resistor_ohm": 0.0, "sense_resistor_tempco_ppm_per_C": 0.0,
             "sense_resistor_in_chamber": False, "voltmeter_linearity_pct_of_range": 0.0,
             "fixture_alignment_rad": 0.0, "item_temperature_C": 0.0}


# ------------------------------------------------------------------------------------
# fixtures: serials through the real pipeline
# ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def lot(tmp_path_factory):
    d = tmp_path_factory.mktemp("unc")
    truths = simulate.write_lot(d, "LUNC", n_serials=2, seed=41, stand=FAST_STAND)
    meta = lot_reader.load_lot(d / "LUNC")
    outs = {s["serial"]: measure(d / "LUNC", meta, s, CFG)
            for s in meta["serials"]}
    return truths, outs, meta


@pytest.fixture(scope="module")
def evaluated(lot):
    _, outs, meta = lot
    return {s: unc.evaluate(o, meta, CFG) for s, o in outs.items()}


def _problem(out):
    return mc_problem.Problem(out.runs, out.gamma, out.R_ohm,
                       out.results["reference_temperature_C"])


def test_nominal_model_reproduces_the_pipeline(lot):
    """The Monte Carlo re-runs the pipeline's own solve: unperturbed it gives its values."""
    _, outs, _ = lot
    for out in outs.values():
        nom = prop.propagate(_problem(out), prop.Effects(1))
        c = out.results["coefficients"]
        n = 0
        for k in mc_problem.MC_KEYS:
            if c[k]["value"] is not None:
                assert nom[k][0] == pytest.approx(c[k]["value"], rel=1e-9, abs=1e-15), k
                n += 1
        assert n == len(mc_problem.MC_KEYS)


def test_every_coefficient_gets_U_and_results_validate(lot, evaluated):
    truths, outs, meta = lot
    schema = spec_schema("results.schema.json")
    for s, out in outs.items():
        ub = evaluated[s]
        assert ub["missing"] == []
        for k, e in out.results["coefficients"].items():
            if e["value"] is None:
                continue
            u = ub["coefficients"][k]
            lo, hi = u["coverage_interval"]
            assert lo <= e["value"] <= hi, k
            if k in rcomp.ASYMMETRIC:   # chi-square interval: no U, the interval and its p
                assert u["U"] is None and u["k"] is None, k
                assert 0 < lo < e["value"] < hi, k
                assert u["coverage_probability"] == pytest.approx(rcomp.coverage_probability(2))
                continue
            assert u["U"] > 0 and np.isfinite(u["U"]), k
            # k from the coefficient's Monte Carlo distribution at p = 95.45 %: between the
            # rectangular 1.65 and a few-dof t tail; U = k * u exactly with the stated k
            # (random components: Student t of their effective dof, up to t(1) = 14)
            kmax = 3.0 if k in prop.MC_KEYS else 14.0
            assert 1.5 <= u["k"] <= kmax and u["k"] == round(u["k"], 2), (k, u["k"])
            assert u["U"] == pytest.approx(u["k"] * ub["u"][k], rel=1e-12), k
        assert ub["draws"] >= 10_000
    out = copy.deepcopy(outs[next(iter(outs))])
    res = copy.deepcopy(evaluate(out, meta, CFG, "test", "0" * 64).results)
    for k, e in res["coefficients"].items():
        if k in rcomp.ASYMMETRIC and e["value"] is not None:
            assert e["U"] is None and e["k"] is None, k
            assert len(e["coverage_interval"]) == 2 and 0 < e["coverage_probability"] < 1, k
            continue
        assert (e["U"] is None) == (e["value"] is None), k
    res["certificate_id"] = "X"
    jsonschema.Draft202012Validator(schema).validate(res)
    # the conformity statement travels in results.json with the verdicts
    assert res["conformity_statement"]["verdict"] in ("pass", "fail", "inconclusive")


def test_same_archive_gives_bit_identical_U(lot, evaluated):
    _, outs, meta = lot
    s = next(iter(outs))
    again = unc.evaluate(outs[s], meta, CFG)
    for k, u in evaluated[s]["coefficients"].items():
        assert again["coefficients"][k]["U"] == u["U"], k  # exact, not approx
    assert mc_problem.serial_seed(CFG["uncertainty"]["seed"], "A") != mc_problem.serial_seed(
        CFG["uncertainty"]["seed"], "B")
    assert mc_problem.serial_seed(1, "A") != mc_problem.serial_seed(2, "A")


def test_monte_carlo_agrees_with_first_order_gum(evaluated):
    """GUM S1 validation in the spirit of its clause 8: MC and the law of propagation agree."""
    for ub in evaluated.values():
        for k, u in ub["u"].items():
            if k in mc_problem.MC_KEYS:
                assert u == pytest.approx(ub["u_gum"][k], rel=0.03), k
                # and every source's contribution separately (where it is not ~0)
                for b in ub["budget"][k]:
                    if b["u_gum"] > 0.05 * u:
                        assert b["u"] == pytest.approx(b["u_gum"], rel=0.05), (k, b["key"])


def test_budget_adds_up_in_quadrature(evaluated):
    for ub in evaluated.values():
        for k in mc_problem.MC_KEYS:
            if k in ub["u"]:
                rss = math.sqrt(sum(b["u"] ** 2 for b in ub["budget"][k]))
                assert rss == pytest.approx(ub["u"][k], rel=0.03), k


def test_each_source_enters_as_the_physics_says(lot):
    """Analytic sensitivities of the simplest paths through the solve."""
    _, outs, meta = lot
    out = next(iter(outs.values()))
    P = _problem(out)
    inp = bsrc.stand_inputs(meta, CFG, out.R_ohm)
    src = bsrc.build_sources(P, inp)
    _, by = prop.gum_first_order(P, src)
    c = out.results["coefficients"]
    r3 = math.sqrt(3.0)
    # spindle level: a rotation about the spindle goes one to one into delta
    assert by["deltaO"]["level"] == pytest.approx(inp["level_rad"] / r3, rel=0.02)
    assert by["deltaP"]["level"] == pytest.approx(inp["level_rad"] / r3, rel=0.02)
    # voltmeter offset: a constant current error e/R, all of it in K0, none in K1
    e_mA = 0.003 / 100 * 10 / out.R_ohm * 1e3
    assert by["K0"]["volt_offset"] == pytest.approx(e_mA / r3, rel=1e-6)
    assert by["K1"]["volt_offset"] < 1e-9 * c["K1"]["value"]
    # voltmeter gain and sense resistor: pure scale factors, cancel in every ratio
    assert by["K1"]["volt_gain"] / c["K1"]["value"] == pytest.approx(0.003 / 100 / r3, rel=1e-3)
    assert by["k0"]["volt_gain"] < 1e-9 * abs(c["k0"]["value"])
    assert by["deltaO"]["resistor"] < 1e-9 * abs(c["deltaO"]["value"])
    # g_local: K1 scales as 1/g_local
    g = meta["stand"]["g_local_m_s2"]
    g_lim = meta["stand"]["g_local_uncertainty_m_s2"]          # stated (issue 23)
    assert by["K1"]["g_local"] / c["K1"]["value"] == pytest.approx(g_lim / r3 / g, rel=1e-3)
    # temperature: the T0 run's error moves K1 at T0 along the K1 slope of its side
    h = out.tmodels["K1"]
    i0 = int(np.argmin(np.abs(h["dT_C"])))
    slope = h["slope_above"] if h["dT_C"][i0] > 0 else h["slope_below"]
    assert by["K1"]["temperature"] == pytest.approx(abs(slope) * 0.1 / r3, rel=0.05)
    # head: an error along IA at every position is like readout noise of that size, so
    # through the exact fit of each run it can never add more than a/sqrt3 * |row of pinv|
    for key, col in (("K1", 1), ("K0", 0)):
        i0 = [i for i, r in enumerate(out.runs) if r["setpoint_C"] == 20][0]
        w = P.Xp[i0][col] * P.dYda[i0]
        w8 = np.r_[w[0] + w[8], w[1:8]]
        bound = 2e-5 / r3 * np.sqrt(np.sum(w8**2)) * 1.1  # the hinge weights the T0 run ~1
        assert 0 < by[key]["head"] < bound, key


def test_random_components_use_the_statistics_of_few_samples(lot, evaluated):
    _, outs, _ = lot
    for s, out in outs.items():
        ub = evaluated[s]["coefficients"]
        c = out.results["coefficients"]
        nL = len(out.stability["details"]["launch_means_g"])
        # k0L from nL launches: the 95.45 % chi-square upper bound of sigma_L, times tP
        p = rcomp.coverage_probability(2.0)
        from scipy.stats import chi2
        hi = math.sqrt((nL - 1) / chi2.ppf((1 - p) / 2, nL - 1))
        lo = math.sqrt((nL - 1) / chi2.ppf((1 + p) / 2, nL - 1))
        assert ub["k0L"]["U"] is None
        assert ub["k0L"]["coverage_interval"] == pytest.approx(
            [c["k0L"]["value"] * lo, c["k0L"]["value"] * hi], rel=1e-9)
        assert ub["k0L"]["coverage_probability"] == pytest.approx(p)
        assert ub["k0D"]["U"] == pytest.approx(ub["gammaD"]["U"] * CFG["random"]["horizon_h"])
        for k in ("k1", "p", "k0F"):
            lo_k, hi_k = ub[k]["coverage_interval"]
            assert ub[k]["U"] is None and 0 < lo_k < c[k]["value"] < hi_k, k
        assert ub["k0_random"]["U"] > 0
        # issue 23: the bias instability's chi-square interval is an interval, not +- U
        lo_b, hi_b = ub["bias_instability"]["coverage_interval"]
        assert ub["bias_instability"]["U"] is None
        assert lo_b < c["bias_instability"]["value"] < hi_b


def test_sigma_interval_has_its_coverage():
    rng = np.random.default_rng(3)
    p = rcomp.coverage_probability(2.0)
    hits = 0
    n = 4000
    x = rng.normal(0, 1.0, (n, 5))
    s = x.std(axis=1, ddof=1)
    for si in s:
        lo, hi = rcomp.sigma_interval(float(si), 4, p)
        hits += lo <= 1.0 <= hi
    assert hits / n == pytest.approx(p, abs=0.012)  # binomial 3-sigma: 0.010


def test_drift_slope_uncertainty_covers_the_true_drift():
    """Launches with a Gauss-Markov fluctuation (the simulator's model) and a known drift.

    A 1 h record holds only ~6 correlation times (tau = 300 s) of the fluctuation, so
    the drift's uncertainty is itself poorly known; the AR(1) model of the window
    means (with the regression-aware rho) reaches ~92 %.  Tolerance: 88..99 % of
    400 launches (binomial 3-sigma ~ +-4 %).
    """
    from scipy.signal import lfilter

    rng = np.random.default_rng(5)
    tr = simulate.DEFAULT_TRUTH
    n, dt, tau, sig = 3600, 1.0, tr["fluct_tau_s"], tr["fluct_sigma_g"]
    a = math.exp(-dt / tau)
    t = np.arange(n) * dt
    k = 2.0
    p = rcomp.coverage_probability(k)
    hits, N = 0, 400
    for _ in range(N):
        w = rng.normal(0, sig * math.sqrt(1 - a * a), n)
        x = lfilter([1.0], [1.0, -a], w, zi=[a * rng.normal(0, sig)])[0]
        b = 3e-3 + tr["gammaD_g_per_h"] * t / 3600 + x + rng.normal(0, 5e-6, n)
        d = rcomp.drift_slope_uncertainty(t, b, 100.0)
        g = np.polyfit(t / 3600, b, 1)[0]
        U = rcomp.t_quantile(0.5 + p / 2, d["nu_eff"]) * d["u_g_per_h"]
        hits += abs(g - tr["gammaD_g_per_h"]) <= U
    assert 0.88 <= hits / N <= 0.99


# ------------------------------------------------------------------------------------
# coverage: simulated stands whose errors follow the budget's model
# ------------------------------------------------------------------------------------

def truth_coefficients(tr):
    """results.json values of a simulator truth (units of the results format)."""
    K1 = tr["K1_mA_per_g"]
    t = {"K1": K1, "K0": tr["k0_g"] * K1, "K2": tr["k2_g_per_g2"] * K1,
         "K3": tr["k3_g_per_g3"] * K1, "MO": tr["deltaO_rad"] * K1, "MP": tr["deltaP_rad"] * K1,
         "MiP": tr["deltaIP_g_per_g2"] * K1, "k0": tr["k0_g"], "k2": tr["k2_g_per_g2"],
         "k3": tr["k3_g_per_g3"], "deltaO": tr["deltaO_rad"], "deltaP": tr["deltaP_rad"],
         "deltaIP": tr["deltaIP_g_per_g2"]}
    for key in ("lambdaT1", "lambdaT2", "gammaOT1", "gammaOT2", "gammaPT1", "gammaPT2"):
        t[key] = tr[key + ("_g_per_degC" if key.startswith("lambda") else "_rad_per_degC")]
    t["betaT1"], t["betaT2"] = tr["betaT1_ppm_per_degC"], tr["betaT2_ppm_per_degC"]
    return t


def simulate_runs(rng, su, g_lim, r_res, setpoints=(-40, 20, 80), mounts=("OA", "PA"),
                  strokes=6, curvature_ppm_per_degC2=0.0):
    """Position means of one serial from a stand with every error of the budget's model.

    Random per visit: dividing-head angle (std head_error_rad) and readout noise
    (mean of readings_per_position readings).  Systematic, drawn once within the
    stated limits (rectangular): acceleration setting per position and run,
    spindle level per run, temperature per setpoint, voltmeter offset, gain and the
    gain's difference between the polarities, sense resistor, g_local.
    """
    st = simulate.DEFAULT_STAND
    tr = simulate.serial_truth(simulate.DEFAULT_TRUTH, rng)
    g_st, R_st = st["g_local_m_s2"], 1000.02
    gam_true = (g_st + rng.uniform(-1, 1) * g_lim) / model.G_N_M_S2
    off = rng.uniform(-1, 1) * su["voltmeter_pct_of_range"] / 100 * su["voltmeter_range_V"]
    gain = rng.uniform(-1, 1) * su["voltmeter_pct_of_range"] / 100
    # the reading term's difference between polarities (issue 23: the budget counts it
    # at the full limit besides the common gain, so the stand draws it so)
    pol = rng.uniform(-1, 1) * su["voltmeter_pct_of_range"] / 100
    R_true = R_st + rng.uniform(-0.5, 0.5) * r_res
    dTm = {sp: rng.uniform(-1, 1) * su["temperature_C"] for sp in setpoints}
    th = model.position_angles_rad()
    runs = []
    for m in mounts:
        for sp in setpoints:
            T_true = sp + rng.normal(0, st["chamber_offset_C"])
            c = simulate.coefficients_at(tr, T_true, T0, m)
            if curvature_ppm_per_degC2:
                f = 1 + curvature_ppm_per_degC2 * 1e-6 * (T_true - T0) ** 2
                c = {k: v * f for k, v in c.items()}
            da = (rng.uniform(-1, 1, 8) * su["acceleration_setting_g"])[[0, 1, 2, 3, 4, 5, 6, 7, 0]]
            eps = rng.uniform(-1, 1) * su["level_arcsec"] * bsrc.ARCSEC_RAD
            e = rng.normal(0, st["head_error_rad"], (strokes, 9))
            current = simulate.output_mA(c, gam_true, m, th[None, :] + eps + e) + c["K1"] * da
            current = current + rng.normal(0, st["noise_g"] * c["K1"]
                                           / math.sqrt(st["readings_per_position"]), (strokes, 9))
            V = (current * 1e-3 * R_true) * (1 + gain + pol * np.sign(current)) + off
            runs.append({"mount": m, "setpoint_C": sp, "temperature_C": T_true + dTm[sp],
                         "Y_mA": V / R_st * 1e3})
    return tr, runs, R_st


def coverage_run(n_serials, su, g_lim, r_res, seed, draws=1000, res_V=0.0, **kw):
    rng = np.random.default_rng(seed)
    meta = {"stand": {"g_local_m_s2": simulate.DEFAULT_STAND["g_local_m_s2"],
                      "g_local_uncertainty_m_s2": g_lim,
                      "uncertainty": {**NO_STATED, **su, "resolution_V": res_V}}}
    cfg = {"uncertainty": {"sense_resistor_resolution_ohm": r_res}}
    gamma = simulate.DEFAULT_STAND["g_local_m_s2"] / model.G_N_M_S2
    err = {k: [] for k in mc_problem.MC_KEYS}
    us = {k: [] for k in mc_problem.MC_KEYS}
    Us = {k: [] for k in mc_problem.MC_KEYS}
    for _ in range(n_serials):
        tr, runs, R = simulate_runs(rng, su, g_lim, r_res, **kw)
        P = mc_problem.Problem(runs, gamma, R, T0)
        nom = prop.propagate(P, prop.Effects(1))
        src = bsrc.build_sources(P, bsrc.stand_inputs(meta, cfg, R))
        mc = prop.monte_carlo(P, src, draws, rng, per_source=False)
        t = truth_coefficients(tr)
        for k in mc_problem.MC_KEYS:
            err[k].append(nom[k][0] - t[k])
            us[k].append(mc["u"][k])
            Us[k].append(mc["U_p"][k])
    out = {}
    for k in mc_problem.MC_KEYS:
        e, u, U = np.array(err[k]), np.array(us[k]), np.array(Us[k])
        # coverage of the pipeline's U (k from the distribution) and of a fixed 2u
        out[k] = {"coverage": float(np.mean(np.abs(e) <= U)),
                  "coverage_2u": float(np.mean(np.abs(e) <= 2.0 * u)),
                  "ratio": float(np.mean(u) / np.sqrt(np.mean(e**2)))}
    return out


def test_coverage_with_the_declared_stand_errors():
    """Stand errors drawn within the lot.yaml limits (rectangular) plus the random errors.

    Tolerance: each coefficient's U (k from its Monte Carlo distribution, issue 11)
    holds the truth in 92..99 % of 300 serials (binomial 3-sigma about 95.45 % is
    91.8..99.1 %).  The rectangular-dominated k0 and K0 (voltmeter offset), which a
    fixed k = 2 covers in 100 %, must come down to <= 98 %.  Pooled over all
    coefficients the coverage is 95 % +- 3 %.  Not inflated: the mean u is
    within 0.85..1.20 of the rms of the actual errors (sampling of 300 serials
    ~ +-4 %, and the t-scaling of Type A variances from 6 strokes allows ~+12 %).
    """
    cov = coverage_run(300, DEMO_U, 5e-5, 0.01, seed=101, res_V=1e-7)
    pooled = np.mean([v["coverage"] for v in cov.values()])
    for k, v in cov.items():
        assert 0.92 <= v["coverage"] <= 0.99, (k, v)
        assert 0.85 <= v["ratio"] <= 1.20, (k, v)
    for k in ("k0", "K0"):
        assert cov[k]["coverage"] <= 0.98 < cov[k]["coverage_2u"], (k, cov[k])
    assert 0.92 <= pooled <= 0.98, pooled


def test_coverage_of_the_simulator_stand_without_type_b():
    """The repository simulator's stand (random head angle + readout noise only).

    With the Type B limits set to zero only the stroke scatter remains, and the
    k = 2 intervals must contain the truth about 95 % of the time: every
    coefficient within 92..99 % of 300 serials, pooled 93..97.5 %, and u not above
    1.25 x the actual rms error (t-scaling of 10..20 dof variances: <= 1.12).
    """
    zero = {k: 0.0 for k in DEMO_U}
    zero["voltmeter_range_V"] = 10
    cov = coverage_run(300, zero, 0.0, 0.0, seed=202, res_V=0.0)
    pooled = np.mean([v["coverage"] for v in cov.values()])
    for k, v in cov.items():
        assert 0.92 <= v["coverage"] <= 0.99, (k, v)
        assert 0.85 <= v["ratio"] <= 1.25, (k, v)
    assert 0.93 <= pooled <= 0.975, pooled


def test_more_setpoints_and_hinge_lack_of_fit():
    """Five setpoints work; a curved temperature dependence adds the hinge source."""
    rng = np.random.default_rng(9)
    meta = {"stand": {"g_local_m_s2": simulate.DEFAULT_STAND["g_local_m_s2"],
                      "g_local_uncertainty_m_s2": 5e-5, "uncertainty": {**NO_STATED, **DEMO_U}}}
    gamma = simulate.DEFAULT_STAND["g_local_m_s2"] / model.G_N_M_S2
    sps = (-40, -10, 20, 50, 80)
    _, runs, R = simulate_runs(rng, DEMO_U, 5e-5, 0.01, setpoints=sps)
    P = mc_problem.Problem(runs, gamma, R, T0)
    src = bsrc.build_sources(P, bsrc.stand_inputs(meta, CFG, R))
    straight = prop.lack_of_fit(P, src, np.random.default_rng(1))
    _, runs_c, R = simulate_runs(rng, DEMO_U, 5e-5, 0.01, setpoints=sps,
                                 curvature_ppm_per_degC2=0.2)
    Pc = mc_problem.Problem(runs_c, gamma, R, T0)
    srcc = bsrc.build_sources(Pc, bsrc.stand_inputs(meta, CFG, R))
    curved = prop.lack_of_fit(Pc, srcc, np.random.default_rng(1))
    # 0.2 ppm/degC^2 bends K1 by up to 720 ppm at the ends, far beyond the run noise
    # (a few ppm): a significant lack of fit of the K1 hinge; the straight one gets its
    # term too (issue 23: whether or not the test fires), near zero
    assert straight["K1"][0] < 0.05 * curved["K1"][0]
    # dof: 10 runs - 3 hinge parameters - 1 offset between the mounts (their composites
    # may differ by cross-axis terms: not a lack of fit of the temperature model)
    assert curved["K1"][1] == 5 * 2 - 3 - 1 and curved["K1"][0] > 5e-5  # mA, ~40 ppm of K1
    full = bsrc.build_sources(Pc, bsrc.stand_inputs(meta, CFG, R), curved)
    assert "hinge" in full
    u1 = prop.monte_carlo(Pc, srcc, 2000, np.random.default_rng(2), per_source=False)["u"]
    u2 = prop.monte_carlo(Pc, full, 2000, np.random.default_rng(2), per_source=False)["u"]
    assert u2["betaT1"] > 2 * u1["betaT1"]


def test_mount_pa_absent_leaves_its_coefficients_null():
    rng = np.random.default_rng(4)
    meta = {"stand": {"g_local_m_s2": 9.8106, "g_local_uncertainty_m_s2": 5e-5,
                      "uncertainty": {**NO_STATED, **DEMO_U}}}
    _, runs, R = simulate_runs(rng, DEMO_U, 5e-5, 0.01, mounts=("OA",))
    P = mc_problem.Problem(runs, 9.8106 / model.G_N_M_S2, R, T0)
    src = bsrc.build_sources(P, bsrc.stand_inputs(meta, CFG, R))
    mc = prop.monte_carlo(P, src, 500, rng)
    assert "deltaP" not in mc["u"] and "MP" not in mc["u"] and "gammaPT1" not in mc["u"]
    assert mc["u"]["deltaO"] > 0 and mc["u"]["K1"] > 0


def test_budget_tables_are_built_on_the_report_side_from_the_stated_numbers(evaluated, lot):
    """evaluate returns numbers only; the certificate's budget table (formatting.py) prints
    each coefficient's U and u in the column's unit, rounded to at most half a unit of the
    last printed digit."""
    _, outs, _ = lot
    for s, ub in evaluated.items():
        assert "tables" not in ub
        coeffs = outs[s].results["coefficients"]
        (t,) = formatting.budget_tables(ub, coeffs)
        for j, col in enumerate(t["columns"]):
            key = col["key"]
            scale = 1e6 / abs(coeffs[key]["value"]) if key == "K1" else 1e6
            for row, x in (("U", ub["coefficients"][key]["U"]), ("uc", ub["u"][key]),
                           ("ugum", ub["u_gum"][key])):
                cell = t[row][j]
                last = 10.0 ** -(len(cell.split(".")[1]) if "." in cell else 0)
                assert abs(float(cell) - x * scale) <= 0.5 * last * (1 + 1e-9), (s, key, row)
            assert t["ks"][j] == ub["coefficients"][key]["k"]


def test_ar1_product_is_the_correlation_matrix_times_x():
    """R x without R (two recursions) equals the dense AR(1) matrix rho^|i-j| times x."""
    rng = np.random.default_rng(5)
    for rho in (0.0, 0.3, -0.6, 0.95):
        for shape in ((1,), (2,), (7,), (40, 3)):
            x = rng.normal(size=shape)
            i = np.arange(shape[0])
            R = rho ** np.abs(i[:, None] - i[None, :])
            np.testing.assert_allclose(rcomp.ar1_product(rho)(x), R @ x, rtol=1e-12,
                                       atol=1e-12)
