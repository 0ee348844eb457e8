"""Temperature models: continuous hinge at T0, slopes of each side, hinge residuals."""
from __future__ import annotations

import copy
import pathlib

import numpy as np
import pytest
import yaml
from _shared import suite_config

from accelcal import simulate
from accelcal.issuance import cert_plots
from accelcal.run.serial import evaluate, measure
from accelcal.science import model, results_json, serial_flags, series, temperature

ROOT = pathlib.Path(__file__).resolve().parents[1]


def load_cfg():
    return suite_config()


# ------------------------------------------------------------------ hinge functions
def test_three_runs_determine_the_hinge_exactly():
    dT = np.array([-60.3, 0.2, 59.8])
    c0, s1, s2 = 1.3, 6.5e-4, 6.1e-4
    y = c0 + np.where(dT > 0, s1, s2) * dT
    h = temperature.hinge_fit(dT, y)
    assert h["value_at_T0"] == pytest.approx(c0, rel=1e-13)
    assert h["slope_above"] == pytest.approx(s1, rel=1e-11)
    assert h["slope_below"] == pytest.approx(s2, rel=1e-11)
    assert h["dof"] == 0 and h["n_above"] == 2 and h["n_below"] == 1
    h.update(dT_C=dT, runs=[("OA", -40), ("OA", 20), ("OA", 80)])
    s = results_json.temperature_models({"K1": h})["K1"]
    assert s["dof"] == 0 and s["residual_sd"] is None
    assert s["residual_rms"] < 1e-14
    assert s["unit"] == "mA/g" and s["slope_unit"] == "mA/g/degC"


def test_least_squares_with_more_runs_and_nonlinearity_visible():
    dT = np.array([-60.0, -30.2, 0.3, 29.9, 60.1])
    hinge = 3e-3 + np.where(dT > 0, -3.9e-5, -4.5e-5) * dT
    h = temperature.hinge_fit(dT, hinge)
    assert h["dof"] == 2
    assert h["slope_above"] == pytest.approx(-3.9e-5, rel=1e-10)
    assert h["slope_below"] == pytest.approx(-4.5e-5, rel=1e-10)
    assert np.max(np.abs(h["residuals"])) < 1e-15
    # a curvature the hinge cannot follow shows up in the residual
    q = 2e-8 * dT**2
    hq = temperature.hinge_fit(dT, hinge + q)
    hq.update(dT_C=dT, runs=[("OA", s) for s in (-40, -10, 20, 50, 80)])
    s = results_json.temperature_models({"k0": hq})["k0"]
    assert s["residual_sd"] > 1e-5 and s["dof"] == 2
    assert len(s["residuals"]) == 5 and s["residuals"][0]["setpoint_C"] == -40


def test_one_side_missing_gives_no_slope():
    dT = np.array([-0.2, 30.0, 60.0])
    h = temperature.hinge_fit(dT, 1.0 + 0.01 * np.maximum(dT, 0))
    # the run at -0.2 degC gives the "below" side its only support: still exact
    assert h["slope_above"] == pytest.approx(0.01, rel=1e-10)
    h = temperature.hinge_fit(np.array([0.1, 30.0, 60.0]), np.array([1.0, 1.3, 1.6]))
    assert np.isnan(h["slope_below"]) and h["n_below"] == 0
    h.update(dT_C=[0.1, 30.0, 60.0], runs=[("OA", 20), ("OA", 50), ("OA", 80)])
    assert results_json.temperature_models({"K1": h})["K1"]["slope_below"] is None


def test_hinge_fit_vectorised_over_draws():
    rng = np.random.default_rng(0)
    dT = np.array([-60.0, -30.0, 0.2, 30.0, 60.0])
    Y = rng.normal(size=(7, 5))
    h = temperature.hinge_fit(dT, Y)
    for i in range(7):
        hi = temperature.hinge_fit(dT, Y[i])
        assert h["slope_above"][i] == pytest.approx(hi["slope_above"], rel=1e-12)


# ------------------------------------------------- simulated stands, end to end
def run_sd(truth, stand, mount):
    """Standard deviation of one run's k0 (g), K1 (relative) and delta (rad) from the stand noise.

    Per position mean (mA): white reading noise noise_g/sqrt(n) and the
    dividing-head setting error e (rad, one per visit), which moves the input
    by gamma*sin(theta)*e.  Propagated through the least-squares operator.
    """
    gamma = stand["g_local_m_s2"] / model.G_N_M_S2
    K1 = truth["K1_mA_per_g"]
    th = model.position_angles_rad()
    var = K1**2 * (stand["noise_g"] ** 2 / stand["readings_per_position"]
                   + (gamma * np.sin(th) * stand["head_error_rad"]) ** 2)
    n_str = 2 * stand["cycles"]
    L = model.lsq_operator(gamma, mount, n_str)
    cov = L @ np.diag(np.tile(var, n_str)) @ L.T
    return {"k0": np.sqrt(cov[0, 0]) / K1, "K1": np.sqrt(cov[1, 1]) / K1,
            "delta": np.sqrt(cov[4, 4]) / K1}


def slope_sd(res, truth, stand, quantity, mounts):
    """Standard deviation of (slope_above, slope_below) of a hinge fit from the stand noise."""
    runs = [r for r in res["per_temperature"] if r["mount"] in mounts]
    T0 = res["reference_temperature_C"]
    dT = np.array([r["temperature_C"] - T0 for r in runs])
    sd = np.array([run_sd(truth, stand, r["mount"])[quantity] for r in runs])
    H = temperature.hinge_operator(dT)
    return np.sqrt((H[1] ** 2) @ sd**2), np.sqrt((H[2] ** 2) @ sd**2), float(np.max(sd))


def process(tmp, stand=None, seed=5, lot="LTEMP"):
    truths = simulate.write_lot(tmp, lot, 1, seed=seed, stand=stand)
    meta = yaml.safe_load((tmp / lot / "lot.yaml").read_text())
    out = measure(tmp / lot, meta, meta["serials"][0], load_cfg())
    return out, truths[meta["serials"][0]["serial"]], {**simulate.DEFAULT_STAND, **(stand or {})}


SLOPES = [  # (results keys, truth keys, quantity of run_sd, mounts, scale to result unit)
    (("lambdaT1", "lambdaT2"), ("lambdaT1_g_per_degC", "lambdaT2_g_per_degC"), "k0",
     ("OA", "PA"), 1.0),
    (("betaT1", "betaT2"), ("betaT1_ppm_per_degC", "betaT2_ppm_per_degC"), "K1",
     ("OA", "PA"), 1e6),
    (("gammaOT1", "gammaOT2"), ("gammaOT1_rad_per_degC", "gammaOT2_rad_per_degC"), "delta",
     ("OA",), 1.0),
    (("gammaPT1", "gammaPT2"), ("gammaPT1_rad_per_degC", "gammaPT2_rad_per_degC"), "delta",
     ("PA",), 1.0),
]


def check_slopes(out, truth, stand, k=4.0):
    res = out.results
    c = res["coefficients"]
    for keys, tkeys, q, mounts, scale in SLOPES:
        sds = slope_sd(res, truth, stand, q, mounts)[:2]
        for key, tkey, sd in zip(keys, tkeys, sds):
            err = c[key]["value"] - truth[tkey]
            assert abs(err) < k * sd * scale, (key, err, sd * scale)


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    return process(tmp_path_factory.mktemp("t3"))


def test_slopes_recovered_within_stand_noise(three):
    out, truth, stand = three
    check_slopes(out, truth, stand)


def test_measured_temperature_matters(three):
    """Fitting against setpoints instead of measured temperatures misses betaT by >> noise."""
    out, truth, stand = three
    res = out.results
    runs = res["per_temperature"]
    dT = np.array([r["setpoint_C"] - 20.0 for r in runs])
    K1 = np.array([r["K1"] for r in runs])
    h = temperature.hinge_fit(dT, K1)
    sd1, sd2, _ = slope_sd(res, truth, stand, "K1", ("OA", "PA"))
    err = [h["slope_above"] / h["value_at_T0"] * 1e6 - truth["betaT1_ppm_per_degC"],
           h["slope_below"] / h["value_at_T0"] * 1e6 - truth["betaT2_ppm_per_degC"]]
    assert max(abs(err[0]) / (sd1 * 1e6), abs(err[1]) / (sd2 * 1e6)) > 10


def test_temperature_models_in_results(three):
    out, truth, stand = three
    tm = out.results["temperature_models"]
    for name in ("K0", "K1", "K2", "K3", "MO", "MP", "MiP", "k0", "deltaO", "deltaP"):
        assert name in tm
    assert tm["k0"]["n_runs"] == 6 and tm["k0"]["dof"] == 3      # OA + PA at 3 setpoints
    assert tm["deltaO"]["n_runs"] == 3 and tm["deltaO"]["dof"] == 0
    assert tm["deltaO"]["residual_sd"] is None
    assert tm["k0"]["unit"] == "g" and tm["k0"]["slope_unit"] == "g/degC"
    # values agree with the coefficient table
    c = out.results["coefficients"]
    assert tm["k0"]["slope_above"] == c["lambdaT1"]["value"]
    assert tm["K1"]["value_at_T0"] == c["K1"]["value"]


def test_five_setpoints_without_code_change(tmp_path):
    sp = [-40, -10, 20, 50, 80]
    out, truth, stand = process(tmp_path, stand={"setpoints_C": sp}, seed=8, lot="LFIVE")
    res = out.results
    assert sorted({r["setpoint_C"] for r in res["per_temperature"]}) == sp
    assert len(res["per_temperature"]) == 10
    check_slopes(out, truth, stand)
    tm = res["temperature_models"]
    assert tm["k0"]["dof"] == 7 and tm["deltaO"]["dof"] == 2
    # the truth is a hinge: the residual is at the level of the run noise
    for name, q, mounts in (("k0", "k0", ("OA", "PA")), ("deltaO", "delta", ("OA",))):
        sd_run = slope_sd(res, truth, stand, q, mounts)[2]
        assert tm[name]["residual_sd"] < 2.0 * sd_run, (name, tm[name]["residual_sd"], sd_run)
    # certificate plots show every run
    figs = cert_plots.temperature_plots(out)
    assert len(figs) == 2
    assert figs[0].svg.count("h4v4h-4z") >= 10   # one square marker per run


def curve_the_bias(monkeypatch, q):
    """Make the simulator's bias curve by q (g/degC^2) about T0 (undone by monkeypatch)."""
    orig = simulate.coefficients_at

    def curved(truth, T_C, T0_C, mount):
        c = orig(truth, T_C, T0_C, mount)
        c["K0"] += q * (T_C - T0_C) ** 2 * c["K1"]
        return c

    monkeypatch.setattr(simulate, "coefficients_at", curved)


def test_nonlinear_temperature_dependence_is_visible(tmp_path, monkeypatch):
    """A curvature of the bias that the hinge cannot follow appears in the hinge residual."""
    q = 5e-8  # g/degC^2
    curve_the_bias(monkeypatch, q)
    sp = [-40, -10, 20, 50, 80]
    out, truth, stand = process(tmp_path, stand={"setpoints_C": sp}, seed=8, lot="LCURV")
    res = out.results
    sd_run = slope_sd(res, truth, stand, "k0", ("OA", "PA"))[2]
    assert res["temperature_models"]["k0"]["residual_sd"] > 10 * sd_run


def test_values_at_T0_unbiased_with_five_setpoints(tmp_path):
    """k0 (and delta) at T0 from a hinge of the per-run ratio: no bias with five setpoints.

    The truth's K0 = k0(T)*K1(T) carries lambdaT*betaT*dT^2, which a hinge of K0 cannot
    follow: K0(T0)/K1(T0) from the hinges of K0 and K1 comes out ~10 ug high (control).
    Over four seeds the mean error must stay within 1.5 u_A (u_A/2 is the standard error of
    a mean of four; u_A the stand noise propagated to k0 at T0).
    """
    st = {"setpoints_C": [-40, -10, 20, 50, 80], "launches_s": [300, 300, 900], "ramp": False}
    stand = {**simulate.DEFAULT_STAND, **st}
    err, err_ratio, err_d, uA, uAd = [], [], [], [], []
    for seed in (1, 2, 3, 4):
        out, truth, _ = process(tmp_path / f"s{seed}", stand=st, seed=seed, lot="LBIAS")
        tm, c = out.tmodels, out.results["coefficients"]
        err.append(c["k0"]["value"] - truth["k0_g"])
        err_ratio.append(tm["K0"]["value_at_T0"] / tm["K1"]["value_at_T0"] - truth["k0_g"])
        err_d.append(c["deltaO"]["value"] - truth["deltaO_rad"])
        for name, q, lst in (("k0", "k0", uA), ("deltaO", "delta", uAd)):
            H = temperature.hinge_operator(tm[name]["dT_C"])
            sd = np.array([run_sd(truth, stand, m)[q] for m, _ in tm[name]["runs"]])
            lst.append(float(np.sqrt(H[0] ** 2 @ sd**2)))
        # identities at T0: the mA coefficients are the ratios times K1(T0)
        assert c["K0"]["value"] == pytest.approx(c["k0"]["value"] * c["K1"]["value"], rel=1e-14)
        assert c["MO"]["value"] == pytest.approx(c["deltaO"]["value"] * c["K1"]["value"],
                                                 rel=1e-14)
    u = np.mean(uA)
    assert abs(np.mean(err)) < 1.5 * u, (np.array(err) * 1e6, u * 1e6)
    assert max(abs(e) for e in err) < 4 * u
    assert np.mean(err_ratio) > 4 * u                      # the old estimator's bias
    assert abs(np.mean(err_d)) < 1.5 * np.mean(uAd)


def _finished(tmp, stand, seed, lot, draws=2000):
    cfg = load_cfg()
    cfg["uncertainty"]["mc_draws"] = draws
    simulate.write_lot(tmp, lot, 1, seed=seed, stand=stand)
    meta = yaml.safe_load((tmp / lot / "lot.yaml").read_text())
    meta["_sha256"] = "0" * 64
    out = measure(tmp / lot, meta, meta["serials"][0], cfg)
    done = evaluate(out, meta, cfg, "t", "0" * 64)
    return done, done.results


FIVE = {"setpoints_C": [-40, -10, 20, 50, 80], "launches_s": [300, 300, 3 * 3600],
        "ramp": False}


def test_lack_of_fit_flagged_and_U_widened(tmp_path, monkeypatch):
    """A bias curvature the hinge cannot follow (5 setpoints): flag, and U(k0) includes it;
    the same stand without curvature: no flag."""
    _, clean = _finished(tmp_path / "a", FIVE, 8, "LCLEAN")
    codes = [f["code"] for f in clean["quality_flags"]]
    assert "temperature_model_lack_of_fit" not in codes
    assert "temperature_model_unchecked" not in codes          # five setpoints check it
    q = 5e-8  # g/degC^2
    curve_the_bias(monkeypatch, q)
    out, res = _finished(tmp_path / "b", FIVE, 8, "LCURV")
    lof = [f for f in res["quality_flags"] if f["code"] == "temperature_model_lack_of_fit"]
    assert [f["message"].split(":")[0] for f in lof] == ["k0"]
    assert "included in U" in lof[0]["message"]
    assert "k0" in out.budget["lack_of_fit"]
    src = {b["key"]: b["u"] for b in res["uncertainty_budget"]["coefficients"]["k0"]["sources"]}
    # the excess scatter about the hinge enters U(k0); its size is that of the residuals
    sd = res["temperature_models"]["k0"]["residual_sd"]
    assert src["hinge"] > 0.2 * sd
    assert res["coefficients"]["k0"]["U"] > clean["coefficients"]["k0"]["U"]


def test_three_setpoints_unchecked(tmp_path):
    _, res = _finished(tmp_path, {"launches_s": [300, 300, 3 * 3600], "ramp": False}, 5, "L3")
    codes = [f["code"] for f in res["quality_flags"]]
    assert codes.count("temperature_model_unchecked") == 1
    assert "temperature_model_lack_of_fit" not in codes
    assert "drift_extrapolated" not in codes          # 3 h launch = 0.5 x the 6 h horizon


def test_short_launches_flag_drift_extrapolated(tmp_path):
    _, res = _finished(tmp_path, {"launches_s": [300, 300, 900], "ramp": False}, 5, "LSH")
    f = [x for x in res["quality_flags"] if x["code"] == "drift_extrapolated"]
    assert len(f) == 1 and f[0]["file"].endswith("/stability") and "0.25 h" in f[0]["message"]
    k0D = next(c for c in res["conformity"] if c["characteristic"] == "k0D")
    assert k0D["verdict"] != "pass"


def test_lack_of_fit_flag_is_family_wise(tmp_path, monkeypatch):
    """Six series are tested per serial (k0, K1, k2, k3, deltaO, deltaP): the flag is
    raised at 5 % for the serial (Sidak: 1 - 0.95^(1/6) = 0.85 % per series), so a
    series significant at 2 % alone widens U but does not flag; at 0.1 % it flags."""
    curve_the_bias(monkeypatch, 5e-8)
    out, res = _finished(tmp_path, FIVE, 8, "LFW")
    ub = copy.deepcopy(out.budget)
    tested = [s for s in series.LACK_OF_FIT_SERIES if s in ub["lack_of_fit_tests"]]
    assert len(tested) == 6 and "k0" in ub["lack_of_fit"]
    cfg = load_cfg()

    def codes_with(p):
        ub["lack_of_fit_tests"] = {s: (0.5, d) for s, (_, d) in ub["lack_of_fit_tests"].items()}
        ub["lack_of_fit_tests"]["k0"] = (p, ub["lack_of_fit_tests"]["k0"][1])
        o = copy.deepcopy(out)
        return [f["code"] for f in serial_flags.finish_flags(o, ub, cfg)]

    assert "temperature_model_lack_of_fit" not in codes_with(0.02)
    assert "temperature_model_lack_of_fit" in codes_with(0.001)
    # the real test of this curved bias is far beyond either level
    assert out.budget["lack_of_fit_tests"]["k0"][0] < 1e-3
