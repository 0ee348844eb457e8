"""Issue 23 items 6, 7, 9: honest coverage factors, the adaptive Monte Carlo, model
terms, k1 from the cycles, p's noise and dof, limits judged over the range."""
import math

import numpy as np
import pytest
from _shared import production_config
from scipy import stats

from accelcal import simulate
from accelcal.archive import lot_reader as archive
from accelcal.run.serial import measure
from accelcal.science import run_statistics as rstat
from accelcal.uncertainty import adaptive_mc, conformity
from accelcal.uncertainty import evaluation as unc
from accelcal.uncertainty import mc_problem as prop
from accelcal.uncertainty import propagation as propagation
from accelcal.uncertainty import random_components as rcomp

CFG = production_config()
FAST = {"launches_s": [300, 300, 300, 1800], "ramp": True}


# ------------------------------------------------------------------------------------
# pure functions
# ------------------------------------------------------------------------------------

def test_reading_noise_drops_a_repeating_transient_and_keeps_white_noise_unbiased():
    """A settling transient that repeats in every block of a group is not noise: sigma
    comes back within its statistical error of the white noise; the dof are those of
    the residuals about the profile, less for correlated readings."""
    rng = np.random.default_rng(4)
    n, nb, sig = 20, 3, 5.0
    tr = 60.0 * np.exp(-np.arange(n) / 5.0)

    def groups(transient, ar=0.0):
        out = {}
        for g in range(60):
            blocks = []
            for _ in range(nb):
                e = rng.normal(0, sig, n)
                for i in range(1, n):
                    e[i] += ar * e[i - 1]
                x = e + transient
                blocks.append(x - x.mean())
            out[g] = blocks
        return out

    s, nu, _ = rstat.reading_noise(groups(tr))
    dof = 60 * (nb - 1) * (n - 1)
    assert abs(s - sig) < 3 * sig / math.sqrt(2 * dof)      # transient gone
    assert nu == pytest.approx(dof, rel=0.05)                 # white: hardly any inflation
    # the plain pooled std of the same blocks is 3x the noise (what p reported before)
    plain = np.sqrt(np.mean([np.sum(b ** 2) / (n - 1) for bl in groups(tr).values()
                             for b in bl]))
    assert plain > 2.5 * sig
    _, nu_c, _ = rstat.reading_noise(groups(0.0, ar=0.8))
    assert nu_c < 0.6 * dof                                   # correlated: fewer dof


def test_welch_satterthwaite_and_standard_u_of_a_sigma():
    # two equal parts with nu each: nu_eff = 2 nu; an infinite part adds no denominator
    assert rcomp.welch_satterthwaite([(1.0, 4), (1.0, 4)]) == pytest.approx(8.0)
    assert rcomp.welch_satterthwaite([(1.0, math.inf)]) == math.inf
    # var(s) -> sigma^2 / (2 nu) for large nu (chi distribution)
    nu = 400
    sd = stats.chi(nu).std() / math.sqrt(nu)
    assert rcomp.sigma_standard_u(1.0, nu) == pytest.approx(sd, rel=0.01)
    assert rcomp.student_k(0.9545, math.inf) == pytest.approx(2.0, abs=1e-3)
    assert rcomp.student_k(0.9545, 4) == pytest.approx(stats.t.ppf(0.97725, 4), rel=1e-9)


def test_cycle_scale_factors_are_the_means_of_fs_and_bs():
    run = {"per_stroke": {"K1": np.array([1.0, 3.0, 2.0, 2.0, 5.0, 7.0])}}
    assert rstat.cycle_scale_factors(run).tolist() == [2.0, 2.0, 6.0]
    s, nu = rstat.relative_scatter([np.array([1.0, 1.1, 0.9]), np.array([2.0, 2.2])])
    dev = np.r_[[0.0, 0.1, -0.1], [-0.1 / 2.1, 0.1 / 2.1]]
    assert nu == 3 and s == pytest.approx(math.sqrt(dev @ dev / 3))


def test_printed_tolerance_is_half_the_last_printed_digit():
    assert adaptive_mc.printed_tolerance(8.67e-5) == pytest.approx(0.5e-6)
    assert adaptive_mc.printed_tolerance(3.64) == pytest.approx(0.05)
    assert adaptive_mc.printed_tolerance(10.0) == pytest.approx(0.5)
    assert adaptive_mc.printed_tolerance(0.0) is None


# ------------------------------------------------------------------------------------
# through the real pipeline
# ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def serial3(tmp_path_factory):
    d = tmp_path_factory.mktemp("cov")
    simulate.write_lot(d, "LCOV", n_serials=1, seed=23, stand=FAST)
    meta = archive.load_lot(d / "LCOV")
    out = measure(d / "LCOV", meta, meta["serials"][0], CFG)
    cfg = {**CFG, "uncertainty": {**CFG["uncertainty"], "mc_max_draws": 30000}}
    return out, meta, unc.evaluate(out, meta, cfg), cfg


def test_every_U_is_k_times_u_with_the_k_that_made_it(serial3):
    out, _, ub, _ = serial3
    p = rcomp.coverage_probability(2.0)
    for key, c in ub["coefficients"].items():
        if c["U"] is None:     # an interval: no k, no u, U null
            assert c["k"] is None and ub["u"][key] is None, key
            lo, hi = c["coverage_interval"]
            assert lo < out.results["coefficients"][key]["value"] < hi, key
            continue
        assert c["U"] == c["k"] * ub["u"][key], key            # exactly, bit for bit
        assert c["k"] == round(c["k"], 2), key                  # the printed k
    for key in ("k0L", "k0F", "k1", "p", "bias_instability"):
        assert ub["coefficients"][key]["U"] is None, key
    # the drift rate and the drift: Student t of nu_eff, rounded up to 0.01 (not 2)
    nu = ub["dof"]["gammaD"]
    t = stats.t.ppf(0.5 + p / 2, nu)
    assert ub["coefficients"]["gammaD"]["k"] == pytest.approx(math.ceil(t * 100) / 100)
    assert ub["coefficients"]["k0D"]["k"] == ub["coefficients"]["gammaD"]["k"]
    assert ub["u"]["k0D"] == pytest.approx(ub["u"]["gammaD"] * CFG["random"]["horizon_h"])
    # k0_random: standard uncertainties combined (not the expanded one-sided ones)
    c = out.results["coefficients"]
    f = CFG["random"]["eq3_factor"]
    v = c["k0_random"]["value"]
    parts = []
    for key, nuk in (("k0L", len(out.stability["details"]["launch_means_g"]) - 1),
                     ("k0F", ub["dof"]["k0F"])):
        parts.append(f * f * c[key]["value"] / v * c[key]["value"] / math.sqrt(2 * nuk))
    parts.append(f * f * c["k0D"]["value"] / v * ub["u"]["k0D"])
    assert ub["u"]["k0_random"] == pytest.approx(math.sqrt(sum(x * x for x in parts)))


def test_adaptive_monte_carlo_stops_when_the_printed_U_is_stable(serial3):
    out, meta, ub, cfg = serial3
    mc = ub["monte_carlo"]
    assert mc["adaptive"] and mc["batch_draws"] == 10000
    assert mc["draws"] == mc["batches"] * 10000 == ub["draws"]
    assert mc["draws"] >= 20000
    assert mc["converged"] or mc["draws"] + 10000 > cfg["uncertainty"]["mc_max_draws"]
    # reproducible: the same serial and config give the same draws and the same U
    again = unc.evaluate(out, meta, cfg)
    assert again["draws"] == ub["draws"]
    assert again["coefficients"]["K1"]["U"] == ub["coefficients"]["K1"]["U"]
    # the fixed procedure is one batch
    fixed = {**cfg, "uncertainty": {**cfg["uncertainty"], "mc_adaptive": False}}
    one = unc.evaluate(out, meta, fixed, n_draws=2000)
    assert one["draws"] == 2000 and one["monte_carlo"]["converged"] is None


def test_model_terms_from_the_product_curvature(serial3, tmp_path):
    """Three setpoints: each slope (a side with one setpoint) gets c D / sqrt 12, the value
    at T0 almost nothing (the T0 run fixes it); five setpoints -40..80: no slope term
    (lack of fit instead), the value at T0 the hinge's intercept under a parabola,
    about -514 degC^2 x c (K1: 51 ppm for c = 0.1 ppm/degC^2)."""
    from accelcal.uncertainty import model_terms

    out, _, ub, _ = serial3
    cur = CFG["uncertainty"]["temperature_curvature"]
    P = prop.Problem(out.runs, out.gamma, out.R_ohm, 20.0)
    up = max(P.dT)
    rows = {b["key"]: b for b in ub["budget"]["lambdaT1"]}
    assert rows["model"]["u"] == pytest.approx(cur["k0_g_per_degC2"] * up / math.sqrt(12))
    rows = {b["key"]: b for b in ub["budget"]["betaT2"]}
    assert rows["model"]["u"] == pytest.approx(
        cur["K1_ppm_per_degC2"] * max(-P.dT) / math.sqrt(12))
    K1 = out.results["coefficients"]["K1"]["value"]
    assert ub["model_term"]["K1"] < 0.15 * 30e-6 * K1
    simulate.write_lot(tmp_path, "L5", 1, seed=3, stand={**FAST, "ramp": False,
                                                         "setpoints_C": [-40, -10, 20, 50, 80]})
    meta = archive.load_lot(tmp_path / "L5")
    o5 = measure(tmp_path / "L5", meta, meta["serials"][0], CFG)
    P5 = prop.Problem(o5.runs, o5.gamma, o5.R_ohm, 20.0)
    t5 = model_terms.per_key(model_terms.terms(P5, CFG["uncertainty"]))
    assert not any(k.startswith(("lambda", "beta")) for k in t5)
    # the intercept of a least-squares hinge through c dT^2 at the run temperatures
    # (-40, -10, 20, 50, 80 degC: -514 degC^2 x c at the nominal setpoints)
    X = np.column_stack([np.ones(P5.R), np.maximum(P5.dT, 0), np.minimum(P5.dT, 0)])
    a = abs(np.linalg.lstsq(X, P5.dT ** 2, rcond=None)[0][0])
    assert a == pytest.approx(514, rel=0.05)
    K1m = np.mean(P5.beta_s[:, 1])
    assert t5["K1"] == pytest.approx(a * cur["K1_ppm_per_degC2"] * 1e-6 * K1m, rel=1e-9)
    assert t5["k0"] == pytest.approx(a * cur["k0_g_per_degC2"], rel=1e-9)
    assert t5["K0"] == pytest.approx(t5["k0"] * np.mean(P5.beta_s[:, 1]), rel=1e-12)
    # k0 and K0 move together: one group (one draw) holds both
    g = [x for x in model_terms.terms(P5, CFG["uncertainty"]) if "k0" in x]
    assert len(g) == 1 and set(g[0]) == {"k0", "K0"}


def test_lack_of_fit_leaves_hysteresis_out_and_returns_every_term(tmp_path):
    """Five setpoints, eq. 1 truth: every tested series gets a term (0 when within the
    predicted scatter) whether or not the chi-square test fires."""
    simulate.write_lot(tmp_path, "L5", 1, seed=3, stand={**FAST, "ramp": False,
                                                         "setpoints_C": [-40, -10, 20, 50, 80]})
    meta = archive.load_lot(tmp_path / "L5")
    out = measure(tmp_path / "L5", meta, meta["serials"][0], CFG)
    from accelcal.uncertainty.budget_sources import build_sources, stand_inputs

    P = prop.Problem(out.runs, out.gamma, out.R_ohm, 20.0)
    src = build_sources(P, stand_inputs(meta, CFG, out.R_ohm, 3e-4))
    tests = {}
    lof = propagation.lack_of_fit(P, src, np.random.default_rng(1), tests=tests)
    assert set(lof) == set(tests) and {"k0", "K1"} <= set(lof)
    assert all(sd >= 0 for sd, _ in lof.values())
    # the hysteresis source (3e-4 g loop) must not widen the predicted variance: with it
    # removed from the sources the terms are the same
    src2 = {k: v for k, v in src.items() if k != "hysteresis"}
    lof2 = propagation.lack_of_fit(P, src2, np.random.default_rng(1))
    assert lof2 == lof


def test_k1_is_the_cycles_scatter_and_the_stroke_scatter_a_stand_figure(serial3):
    out, _, ub, _ = serial3
    tP = CFG["random"]["tP"]
    t0 = [r for r in out.runs if r["setpoint_C"] == 20]
    dev = np.concatenate([rstat.cycle_scale_factors(r) / rstat.cycle_scale_factors(r).mean()
                          - 1 for r in t0])
    nu = sum(r["per_stroke"]["K1"].size // 2 - 1 for r in t0)
    assert out.results["coefficients"]["k1"]["value"] == pytest.approx(
        tP * math.sqrt(dev @ dev / nu) * 1e6, rel=1e-9)
    sf = ub["stand_figures"]["k1_stroke_scatter"]
    ks = np.concatenate([r["per_stroke"]["K1"] / r["per_stroke"]["K1"].mean() - 1 for r in t0])
    nus = sum(r["per_stroke"]["K1"].size - 1 for r in t0)
    assert sf["value"] == pytest.approx(tP * math.sqrt(ks @ ks / nus) * 1e6, rel=1e-9)
    assert sf["U"] is None and sf["coverage_interval"][0] < sf["value"] < sf[
        "coverage_interval"][1]


def test_a_limit_over_the_range_is_judged_at_every_temperature_with_U_there(serial3):
    """|k0| <= limit set between k0 at T0 and k0 at the warm end: passes at T0, fails
    when configured over the range (judged where k0(T) is largest, with U there)."""
    import dataclasses

    out, meta, ub, _ = serial3
    rec = dataclasses.replace(out, budget=ub)
    pts = ub["at_temperature"]["k0"]
    assert len(pts) == 3 and all(x["U"] == x["k"] * x["u"] for x in pts)
    k0 = out.results["coefficients"]["k0"]["value"]
    far = max(pts, key=lambda x: abs(x["value"]))
    assert abs(far["value"]) - abs(k0) > 2 * (far["U"] + ub["coefficients"]["k0"]["U"])
    lim = (abs(k0) + abs(far["value"])) / 2
    coeffs = {kk: {**out.results["coefficients"][kk], **ub["coefficients"].get(kk, {})}
              for kk in out.results["coefficients"]}
    base = {"decision_rule": CFG["decision_rule"]}
    at_t0 = conformity.judge(coeffs, rec, {**base, "limits": [
        {"characteristic": "k0", "abs": True, "max": lim}]})[0]
    over = conformity.judge(coeffs, rec, {**base, "limits": [
        {"characteristic": "k0", "abs": True, "max": lim, "applies": "range"}]})[0]
    assert at_t0["verdict"] == "pass" and at_t0["applies"] == "T0"
    assert over["verdict"] == "fail" and over["applies"] == "range"
    assert over["U"] == far["U"] and "every tested temperature" in over["conditions"]
    assert len(over["at_temperatures"]) == 3
