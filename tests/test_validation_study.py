"""Issue 11 validation study: the simulator's extensions and a small version of the study.

The full study is ``make validation`` (docs/validation-study.md); this keeps a small
one (16 serials, both workers) whose bounds fail on a real regression: a budget
missing a source the data carry, or a value biased against its reported truth.
"""
import hashlib
import sys
from pathlib import Path

import pytest
from _shared import suite_config

from accelcal import simulate, simulate_truth
from accelcal.archive import lot_reader
from accelcal.run.serial import measure
from accelcal.uncertainty import mc_problem

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import validation_study as vs  # noqa: E402

CFG = suite_config()
QUIET = {"launches_s": [300, 300, 300, 1800], "ramp": False, "noise_g": 0.0,
         "head_error_rad": 0.0, "chamber_offset_C": 0.0, "temp_noise_C": 0.0}
# Kipp = Kioo: both mounts have the same composite K1, so the truth does not depend on
# whether the pipeline reports ratios of the mA fits or fits of per-run ratios (issue 11)
CROSS = {"Kpp_g_per_g2": 40e-6, "Kipp_g_per_g3": 30e-6, "Koo_g_per_g2": -25e-6,
         "Kioo_g_per_g3": 30e-6}


def _solve(tmp_path, truth=None, stand=None, seed=5):
    truths = simulate.write_lot(tmp_path, "L", 1, seed=seed, stand={**QUIET, **(stand or {})},
                                truth=truth)
    meta = lot_reader.load_lot(tmp_path / "L")
    out = measure(tmp_path / "L", meta, meta["serials"][0], CFG)
    return truths[meta["serials"][0]["serial"]], out


def test_noise_free_cross_axis_data_give_the_composites_exactly(tmp_path):
    """Kpp/Kipp (mount OA) and Koo/Kioo (PA) alias into K0..K3 as reported_truth says.

    Noise-free data, three setpoints: the hinge passes through every run, so the solve
    must return the composite truth to the 10 nV digit of the files (~1e-8 g), while the
    cross-axis terms move k0, k2, k3 and K1 by 15..40 ug/g^n.
    """
    tr, out = _solve(tmp_path, CROSS)
    t = simulate_truth.reported_truth(tr, QUIET)
    c = out.results["coefficients"]
    plain = simulate_truth.reported_truth({k: v for k, v in tr.items() if k not in CROSS}, QUIET)
    for k in mc_problem.MC_KEYS:
        scale = {"K1": 1e-8, "betaT1": 1e-4, "betaT2": 1e-4}.get(k, 1e-8)
        if k.startswith(("lambda", "gamma")):
            scale = 1e-10
        assert c[k]["value"] == pytest.approx(t[k], abs=scale), k
    # the composites are not the plain eq. 1 values: k0 = (k0 + mean Kcc g^2) / (1 + mean Kicc g^2)
    g2 = (simulate.DEFAULT_STAND["g_local_m_s2"] / 9.80665) ** 2
    kcc = (CROSS["Kpp_g_per_g2"] + CROSS["Koo_g_per_g2"]) / 2
    kicc = (CROSS["Kipp_g_per_g3"] + CROSS["Kioo_g_per_g3"]) / 2
    assert t["k0"] == pytest.approx((plain["k0"] + kcc * g2) / (1 + kicc * g2), rel=1e-9)
    assert t["k2"] == pytest.approx((plain["k2"] - kcc) / (1 + kicc * g2), rel=1e-9)
    assert t["K1"] == pytest.approx(plain["K1"] * (1 + kicc * g2), rel=1e-12)
    assert abs(c["k2"]["value"] - plain["k2"]) > 5e-6
    assert abs(c["K1"]["value"] / plain["K1"] - 1) > 1e-5


def test_voltmeter_head_and_hysteresis_extensions_act_as_specified(tmp_path):
    """Voltmeter offset goes into k0 as offset/R/K1, a shared head angle on every graduation
    is a rotation (one to one into delta), hysteresis in the runs shifts each run's bias
    by hT/2 on the branch its thermal history gives."""
    off = 2e-5
    st = {"voltmeter_offset_V": off}
    tr, base = _solve(tmp_path / "a", stand={"voltmeter_offset_V": 1e-12})
    _, o = _solve(tmp_path / "b", stand=st)
    c0, c1 = base.results["coefficients"], o.results["coefficients"]
    R = tr["sense_resistor_ohm"]
    assert c1["k0"]["value"] - c0["k0"]["value"] == pytest.approx(
        off / R * 1e3 / c0["K1"]["value"], rel=1e-3)
    eps = 5e-6
    _, o = _solve(tmp_path / "c", stand={"head_angle_errors_rad": [eps] * 8})
    for k in ("deltaO", "deltaP"):
        assert abs(o.results["coefficients"][k]["value"] - c0[k]["value"]) == pytest.approx(
            eps, rel=1e-3)
    st = {"hysteresis_in_runs": True, "setpoints_C": [-40, 20, 80]}
    hist = simulate.thermal_history({**simulate.DEFAULT_STAND, **st})
    assert hist[("OA", -40)] == 1.0 and hist[("OA", 20)] == -1.0 and hist[("PA", 80)] == -1.0
    _, o = _solve(tmp_path / "d", stand=st)
    # the T0 runs came up from -40 C: heating branch, -hT/2 on the bias
    assert o.results["coefficients"]["k0"]["value"] - c0["k0"]["value"] == pytest.approx(
        -tr["hT_g"] / 2, rel=1e-3)


def test_extensions_off_keep_the_demo_bytes(tmp_path):
    """Every extension at its default value writes exactly the pre-extension lot."""
    st = dict(simulate.EXTENSIONS)
    simulate.write_lot(tmp_path / "a", "LDEMO-001", 1, seed=1, stand=st,
                       truth=simulate.DEMO_TRUTH, serial_truths=simulate.DEMO_SERIAL_TRUTHS)
    demo = ROOT / "demo/archive/LDEMO-001/AL15-00001"
    for p in sorted(demo.rglob("*.csv")):
        q = tmp_path / "a/LDEMO-001/AL15-00001" / p.relative_to(demo)
        assert hashlib.sha256(q.read_bytes()).digest() == hashlib.sha256(p.read_bytes()).digest()


@pytest.fixture(scope="module")
def small_study():
    # one Monte Carlo batch per serial (the adaptive stopping rule does not change what U
    # covers; tests/test_coverage.py tests the rule)
    agg, results = vs.study(n_main=16, n_flag=0, seed=7, workers=2, quick=True,
                            scenarios=["main"], fixed_mc=True)
    return agg["main"], results


# the small study (about 10 s on 2 idle cores): make test-slow, CI runs it
@pytest.mark.slow
def test_small_study_coverage_and_bias(small_study):
    """16 serials of the rich scenario (all extensions on).

    Loose bounds that still fail: every systematic coefficient (values at T0, slopes)
    covered in >= 13/16 serials (a budget missing hysteresis, item temperature or the
    shared head gives about 10/16 for k0 or lambdaT2), and bias within 2.5 u for
    every coefficient; k1 (stroke scatter, drift inside the runs corrected per
    block) covered too (without the correction it is covered in ~3 % of serials).
    """
    a, _ = small_study
    assert a["accepted"] == 16
    c = a["coefficients"]
    for k in mc_problem.MC_KEYS:
        assert c[k]["coverage"] >= 13 / 16, (k, c[k])
        assert abs(c[k]["bias_in_u"]) < 2.5, (k, c[k])
    for k in ("k0L", "p", "gammaD", "k0D", "k1"):
        assert c[k]["coverage"] >= 13 / 16, (k, c[k])
    # the rich data do carry a real, covered error: k0 at T0 sits on the heating branch
    assert c["k0"]["bias"] < -50e-6


# the small study (about 10 s on 2 idle cores): make test-slow, CI runs it
@pytest.mark.slow
def test_small_study_counts_flag_codes(small_study):
    a, results = small_study
    assert set(vs.KNOWN_FLAGS) <= set(a["flags"])
    counted = {f for r in results if "flags" in r for f in r["flags"]}
    assert counted <= set(a["flags"])
    assert all(0.0 <= v <= 1.0 for v in a["flags"].values())


# the small study (about 10 s on 2 idle cores): make test-slow, CI runs it
@pytest.mark.slow
def test_small_study_coverage_factor_and_flag_rate(small_study):
    """Issue 11: k from each coefficient's distribution.  delta/M (fixture alignment,
    rectangular, dominant) get k near p*sqrt(3) = 1.65, the many-source K1, K3, betaT
    close to 2, and k0 more than its plain distribution needs (its U covers the worst
    hysteresis pattern).  The lack-of-fit flag sees the hysteresis in the runs
    (issue 23; linear5 and the other scenarios without it: 0 %,
    docs/validation-study.md)."""
    a, _ = small_study
    c = a["coefficients"]
    for k in ("deltaO", "deltaP", "MO", "MP"):
        assert 1.6 <= c[k]["mean_k"] <= 1.8, (k, c[k]["mean_k"])
    for k in ("K1", "K3", "k3", "betaT1", "betaT2"):
        assert 1.9 <= c[k]["mean_k"] <= 2.1, (k, c[k]["mean_k"])
    assert c["k0"]["mean_k"] > 2.0
    # issue 23: the lack-of-fit test no longer counts the per-setpoint hysteresis as run
    # scatter, so the hysteresis in this scenario's runs (a branch pattern the hinge cannot
    # follow, order unknown to the pipeline) is seen as what it is
    assert a["flags"]["temperature_model_lack_of_fit"] >= 12 / 16


@pytest.mark.slow
def test_scenarios_of_stated_calibrations_and_the_bipolar_voltmeter():
    """Issue 23 scenarios, 6 serials each.  ``stated_missing``: lot.yaml states none of
    the stated calibrations; every serial is certified under the default policy, flagged
    ``stand_limit_assumed``, and the assumed limits are conservative (u above the actual
    errors for every coefficient).  ``bipolar``: a voltmeter whose reading term differs
    between polarities and that has a non-linearity, both within stated limits; k0, K2,
    k2, K3 (where these act and do not cancel) are covered."""
    agg, _ = vs.study(n_main=0, n_flag=6, seed=7, workers=2, quick=True,
                      scenarios=["stated_missing", "bipolar"])
    miss, bip = agg["stated_missing"], agg["bipolar"]
    assert miss["accepted"] == bip["accepted"] == 6
    assert miss["flags"]["stand_limit_assumed"] == 1.0
    assert bip["flags"]["stand_limit_assumed"] == 0.0
    for k in mc_problem.MC_KEYS:
        c = miss["coefficients"][k]
        assert c["coverage"] >= 5 / 6, (k, c)
    # where the assumed limits act (resistor and g_local on K1, fixture on delta, item
    # temperature and the resistor's tempco on the slopes betaT): u above the actual errors
    for k in ("K1", "deltaO", "deltaP", "betaT1", "betaT2"):
        c = miss["coefficients"][k]
        assert c["coverage"] == 1.0 and c["rms_err"] < c["mean_u"], (k, c)
    for k in ("k0", "K0", "K1", "K2", "k2", "K3", "k3"):
        c = bip["coefficients"][k]
        assert c["coverage"] >= 5 / 6 and abs(c["bias_in_u"]) < 2.0, (k, c)


def test_coverage_target_is_judged_per_cell_by_an_exact_binomial_test():
    """80 of 100 covered is significantly below 93 %; 91 of 100 is chance at n = 100."""
    import validation_report as report
    cell = lambda cov, n: {"n": n, "coverage": cov}  # noqa: E731
    agg = {"main": {"coefficients": {"K1": cell(0.80, 100), "k2": cell(0.91, 100),
                                     "k3": cell(0.97, 100)}}}
    j = report.below_target(agg)
    assert j["cells"] == 3 and abs(j["threshold"] - 0.05 / 3) < 1e-15
    assert [(sc, k) for sc, k, *_ in j["below"]] == [("main", "K1"), ("main", "k2")]
    assert [(sc, k) for sc, k, *_ in j["significant"]] == [("main", "K1")]
    # the p-value is the binomial tail P(X <= x | n, 0.93), computed independently here
    from math import comb
    p91 = sum(comb(100, x) * 0.93 ** x * 0.07 ** (100 - x) for x in range(92))
    assert abs(j["below"][1][4] - p91) < 1e-9
