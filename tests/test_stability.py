"""Random bias components (eq. 3) and the Allan deviation of the stability launches."""
from __future__ import annotations

import copy
import math
import re

import allantools
import numpy as np
import pytest
import scipy.stats
import yaml
from _shared import suite_config

from accelcal import simulate
from accelcal.issuance import cert_plots
from accelcal.run.serial import measure
from accelcal.science import stability


def load_cfg():
    return suite_config()


def nbs_data(n=1000):
    """The NBS test set: n0 = 1234567890, n[i+1] = 16807 n[i] mod (2^31 - 1), y = n / (2^31 - 1)."""
    x = np.empty(n)
    v = 1234567890
    for i in range(n):
        x[i] = v / 2147483647
        v = (16807 * v) % 2147483647
    return x


# --------------------------------------------------------------------- Allan deviation
def test_nbs_reference_overlapping_adev():
    y = nbs_data()
    t = np.arange(y.size, dtype=float)
    al = stability.allan_deviation(t, y, taus_s=[1.0, 10.0, 100.0])
    assert al["tau_s"] == [1.0, 10.0, 100.0]
    np.testing.assert_allclose(al["adev_g"], [2.922319e-01, 9.159953e-02, 3.241343e-02],
                               rtol=2e-7)


def test_phase_default_is_a_trap():
    """allantools' default data_type ("phase") gives a different curve on rate data."""
    y = nbs_data()
    _, wrong, _, _ = allantools.oadev(y, rate=1.0, taus=[1.0, 10.0])
    assert abs(wrong[0] / 2.922319e-01 - 1) > 0.5


def test_curve_equals_allantools_oadev_octaves_to_quarter_record():
    rng = np.random.default_rng(7)
    n = 5000
    t = np.arange(n) * 1.0
    y = 1e-3 + rng.normal(0, 5e-6, n) + 1e-9 * t + np.cumsum(rng.normal(0, 2e-8, n))
    al = stability.allan_deviation(t, y)
    taus = al["tau_s"]
    assert taus[0] == 1.0
    assert all(b == 2 * a for a, b in zip(taus, taus[1:]))       # octaves
    assert taus[-1] <= n / 4 < 2 * taus[-1]                       # up to a quarter record
    t_ref, ad_ref, _, n_ref = allantools.oadev(y, rate=1.0, data_type="freq",
                                               taus=np.asarray(taus))
    assert np.array_equal(al["tau_s"], t_ref)
    assert np.array_equal(al["adev_g"], ad_ref)
    assert al["n_pairs"] == [int(v) for v in n_ref]


def test_confidence_intervals_from_edf():
    rng = np.random.default_rng(3)
    y = rng.normal(0, 1e-5, 4000)
    al = stability.allan_deviation(np.arange(y.size, dtype=float), y)
    ad, lo, hi, edf = (np.array(al[k]) for k in ("adev_g", "adev_lo_g", "adev_hi_g", "edf"))
    assert np.all(lo < ad) and np.all(ad < hi)
    # chi-square interval with the reported EDF (NIST SP 1065 eq. 45), 68.3 %
    q = (1 - al["ci"]) / 2
    np.testing.assert_allclose(lo, ad * np.sqrt(edf / scipy.stats.chi2.ppf(1 - q, edf)),
                               rtol=1e-10)
    np.testing.assert_allclose(hi, ad * np.sqrt(edf / scipy.stats.chi2.ppf(q, edf)),
                               rtol=1e-10)
    # fewer independent averages at long tau: intervals widen, EDF falls
    rel = (hi - lo) / ad
    assert np.all(np.diff(rel) > 0) and np.all(np.diff(edf) < 0)
    # the true white-noise curve sigma/sqrt(tau) lies inside most 1-sigma intervals
    true = 1e-5 / np.sqrt(np.array(al["tau_s"]))
    assert np.mean((lo <= true) & (true <= hi)) >= 0.5


def test_noise_identification():
    rng = np.random.default_rng(11)
    white = rng.normal(0, 1.0, 8192)
    al = stability.allan_deviation(np.arange(white.size, dtype=float), white)
    assert al["noise_alpha"][:5] == [0] * 5               # white FM
    rw = np.cumsum(rng.normal(0, 1.0, 8192))
    al = stability.allan_deviation(np.arange(rw.size, dtype=float), rw)
    assert al["noise_alpha"][:5] == [-2] * 5              # random-walk FM


def test_white_noise_coefficient_at_one_second_with_unit():
    """At 10 Hz, white noise sigma per reading gives N = sigma*sqrt(0.1 s) g/sqrt(Hz)."""
    rng = np.random.default_rng(5)
    sigma, dt = 2e-5, 0.1
    y = rng.normal(0, sigma, 36000)
    al = stability.allan_deviation(np.arange(y.size) * dt, y)
    assert al["tau_s"][0] == pytest.approx(dt)
    nt = stability.noise_terms(al)
    assert nt["white_noise_tau_s"] == pytest.approx(1.0, rel=0.3)
    assert nt["white_noise_g_per_sqrt_Hz"] == pytest.approx(sigma * math.sqrt(dt), rel=0.05)
    assert nt["white_noise_m_s_per_sqrt_h"] == pytest.approx(
        nt["white_noise_g_per_sqrt_Hz"] * 9.80665 * 60)


def test_bias_instability_is_flat_minimum_over_0664():
    rng = np.random.default_rng(2)
    n = 20000
    # white noise plus a slow random walk: the curve has a minimum inside the range
    y = rng.normal(0, 5e-6, n) + np.cumsum(rng.normal(0, 3e-9, n))
    al = stability.allan_deviation(np.arange(n, dtype=float), y)
    nt = stability.noise_terms(al)
    assert nt["bias_instability_g"] == min(al["adev_g"]) / 0.664
    assert nt["floor_resolved"]
    assert 1.0 < nt["adev_min_tau_s"] < al["tau_s"][-1]
    # pure white noise: still falling at the longest tau, flagged as an upper bound
    al = stability.allan_deviation(np.arange(n, dtype=float), rng.normal(0, 5e-6, n))
    assert not stability.noise_terms(al)["floor_resolved"]


def test_dropped_readings_are_filled_on_the_grid():
    rng = np.random.default_rng(4)
    t = np.arange(2000, dtype=float)
    y = rng.normal(0, 1e-5, t.size)
    keep = np.ones(t.size, bool)
    keep[[100, 101, 1500]] = False
    al = stability.allan_deviation(t[keep], y[keep])
    assert al["n_filled"] == 3 and al["n_samples"] == 2000
    with pytest.raises(ValueError):
        stability.regular_series(np.array([0.0, 1.0, 2.5, 3.0, 4.0]), np.zeros(5))


# --------------------------------------------------------------- eq. 3 components
def test_k0L_is_tP_times_sample_std_exactly():
    means = [4.5e-3, 4.507e-3, 4.493e-3, 4.511e-3]
    for tP in (2.7, 3.0):
        k0L, s = stability.launch_repeatability(means, tP)
        assert k0L == tP * np.std(means, ddof=1)
        assert s == np.std(means, ddof=1)
    assert math.isnan(stability.launch_repeatability([1e-3], 3.0)[0])


def test_drift_line_and_horizon():
    t = np.arange(0, 7200, 1.0)
    gD = -4e-6                                         # g/h
    b = 2e-3 + gD * t / 3600.0
    slope, icpt = stability.drift_rate(t, b)
    assert slope == pytest.approx(gD, rel=1e-9)
    assert icpt == pytest.approx(2e-3, rel=1e-12)
    cfg = {**load_cfg()["random"], "horizon_h": 6.0}
    launches = [(t, b, np.full(t.size, 20.0)), (t[:600], b[:600] + 1e-6, np.full(600, 20.0))]
    rc = stability.random_components(launches, cfg)
    assert rc["details"]["longest_launch"] == 0
    assert rc["coefficients"]["gammaD"]["value"] == pytest.approx(gD, rel=1e-9)
    assert rc["coefficients"]["k0D"]["value"] == pytest.approx(abs(gD) * 6.0, rel=1e-9)


def test_fluctuation_windows_suppress_white_noise():
    """White noise only: sigma_F is the noise averaged over a window, not the raw noise."""
    rng = np.random.default_rng(8)
    t = np.arange(0, 3600 * 4, 1.0)
    sigma = 5e-6
    b = 1e-3 + 2e-6 * t / 3600 + rng.normal(0, sigma, t.size)
    sF = stability.fluctuation_sigma(t, b, 100.0)
    assert sF == pytest.approx(sigma / 10.0, rel=0.25)
    # a slow fluctuation (Gauss-Markov, tau 600 s) is kept
    gm = simulate._gauss_markov(t.size, 1.0, 3e-6, 600.0, rng)
    sF2 = stability.fluctuation_sigma(t, b + gm, 100.0)
    assert 1.5e-6 < sF2 < 4e-6
    # window means cover every full window of the record
    assert stability.window_means(t, b, 100.0).size == 144


def test_eq3_factor_is_configurable():
    rng = np.random.default_rng(9)
    L = []
    for dur in (600, 600, 600, 3600):
        t = np.arange(dur, dtype=float)
        L.append((t, 1e-3 + rng.normal(0, 7e-6) + rng.normal(0, 5e-6, dur), np.full(dur, 20.0)))
    base = load_cfg()["random"]
    out = {}
    for f in (0.5, 1.0):
        rc = stability.random_components(L, {**base, "eq3_factor": f})
        c = rc["coefficients"]
        parts = [c[k]["value"] for k in ("k0L", "k0D", "k0F")]
        assert c["k0_random"]["value"] == pytest.approx(f * math.sqrt(sum(p * p for p in parts)),
                                                        rel=1e-12)
        out[f] = c["k0_random"]["value"]
    assert out[1.0] == pytest.approx(2 * out[0.5], rel=1e-12)


def test_no_launch_gives_null_with_reason():
    rc = stability.random_components([], load_cfg()["random"])
    for k, e in rc["coefficients"].items():
        assert e["value"] is None and e["reason"], k


# -------------------------------------------------------------- end to end (pipeline)
@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    d = tmp_path_factory.mktemp("stab")
    # a 4 h long launch so the drift slope is well determined (see test below)
    truths = simulate.write_lot(d, "LSTAB", 1, seed=21,
                                stand={"launches_s": [600, 600, 600, 600, 4 * 3600]})
    lot = d / "LSTAB"
    meta = yaml.safe_load((lot / "lot.yaml").read_text())
    cfg = load_cfg()
    out = measure(lot, meta, meta["serials"][0], cfg)
    s = meta["serials"][0]
    return {"lot": lot, "meta": meta, "cfg": cfg, "out": out, "truth": truths[s["serial"]],
            "serial": s}


def _launches_from_csv(sv):
    """Launches read independently of the pipeline, converted with K1 at T0 (g)."""
    s = sv["serial"]
    K1 = sv["out"].results["coefficients"]["K1"]["value"]
    R = float(s["sense_resistor_ohm"])
    files = sorted((sv["lot"] / s["serial"] / "stability").glob("launch*.csv"),
                   key=lambda p: int(p.stem[6:]))
    L = []
    for f in files:
        a = np.loadtxt(f, delimiter=",", skiprows=1)
        L.append((a[:, 0], a[:, 1] / R * 1e3 / K1))
    return L


def test_pipeline_k0L_equals_tP_std_of_launch_means(serial):
    L = _launches_from_csv(serial)
    tP = serial["cfg"]["random"]["tP"]
    res = serial["out"].results
    c, T0 = res["coefficients"], res["reference_temperature_C"]
    s = serial["serial"]
    files = sorted((serial["lot"] / s["serial"] / "stability").glob("launch*.csv"),
                   key=lambda p: int(p.stem[6:]))
    # each launch corrected to T0 with lambdaT at its median temperature (issue 11)
    dT = [float(np.median(np.loadtxt(f, delimiter=",", skiprows=1)[:, 2])) - T0 for f in files]
    corr = [d * (c["lambdaT1"]["value"] if d > 0 else c["lambdaT2"]["value"]) for d in dT]
    assert res["stability_launches"]["T0_correction_g"] == pytest.approx(corr, rel=1e-9)
    # each launch averaged over the same initial window: the shortest launch
    w = min(t[-1] - t[0] for t, _ in L)
    means = [float(np.mean(b[(t - t[0]) <= w])) - k for (t, b), k in zip(L, corr)]
    k0L = serial["out"].results["coefficients"]["k0L"]
    assert k0L["unit"] == "g"
    assert k0L["value"] == pytest.approx(tP * np.std(means, ddof=1), rel=1e-12)


def test_pipeline_allan_is_allantools_on_longest_launch(serial):
    L = _launches_from_csv(serial)
    t, b = max(L, key=lambda x: x[0][-1] - x[0][0])
    al = serial["out"].results["allan"]
    _, ref, _, _ = allantools.oadev(b, rate=1.0, data_type="freq", taus=np.array(al["tau_s"]))
    np.testing.assert_allclose(al["adev_g"], ref, rtol=1e-10)
    assert al["tau_s"][-1] <= (t.size / 4)
    # white noise of the stand (5 ug per reading at 1 Hz) read at tau = 1 s
    st = simulate.DEFAULT_STAND
    assert al["white_noise_tau_s"] == 1.0
    assert al["white_noise_unit"] == "g/sqrt(Hz)"
    assert al["white_noise_g_per_sqrt_Hz"] == pytest.approx(
        st["noise_g"] * math.sqrt(1.0 / st["launch_rate_Hz"]), rel=0.05)
    bi = serial["out"].results["coefficients"]["bias_instability"]
    assert bi["value"] == min(al["adev_g"]) / 0.664


def test_pipeline_drift_recovered(serial):
    c = serial["out"].results["coefficients"]
    tr = serial["truth"]
    # standard deviation of a least-squares slope over a record of length T (s):
    # white noise s_w at 1 Hz: 12 s_w^2 / T^3; Gauss-Markov (s_gm, tau_c << T):
    # 12 * 2 s_gm^2 tau_c / T^3.  In g/h: times 3600.
    T = 4 * 3600.0
    var = 12 * (simulate.DEFAULT_STAND["noise_g"] ** 2
                + 2 * tr["fluct_sigma_g"] ** 2 * tr["fluct_tau_s"]) / T**3
    sd_g_per_h = math.sqrt(var) * 3600.0
    assert c["gammaD"]["value"] == pytest.approx(tr["gammaD_g_per_h"], abs=4 * sd_g_per_h)
    assert 4 * sd_g_per_h < 0.5 * tr["gammaD_g_per_h"]    # the test can tell drift from none
    assert c["k0D"]["value"] == pytest.approx(abs(c["gammaD"]["value"]) * 6.0, rel=1e-12)


def test_pipeline_k1_and_p_definitions(serial):
    """k1 = tP * pooled std of the cycles' K1 at T0 (ppm); p = tP * reading noise (g)."""
    out, cfg = serial["out"], serial["cfg"]
    tP = cfg["random"]["tP"]
    c = out.results["coefficients"]
    st = simulate.DEFAULT_STAND
    # the stand's reading-to-reading noise is 5 ug
    assert c["p"]["value"] == pytest.approx(tP * st["noise_g"], rel=0.1)
    assert c["p"]["unit"] == "g" and c["k1"]["unit"] == "ppm"
    # issue 23: k1 is the scatter of the cycles' K1 (FS and BS averaged) at T0
    t0 = [r for r in out.runs if r["setpoint_C"] == 20]
    cyc = [r["per_stroke"]["K1"].reshape(-1, 2).mean(axis=1) for r in t0]
    dev = np.concatenate([k / k.mean() - 1 for k in cyc])
    dof = sum(k.size - 1 for k in cyc)
    assert c["k1"]["value"] == pytest.approx(tP * np.sqrt(np.sum(dev**2) / dof) * 1e6,
                                             rel=1e-9)


def test_stability_plots(serial):
    figs = cert_plots.stability_plots(serial["out"])
    assert len(figs) == 2
    allan_svg = figs[1].svg
    assert "white noise" in figs[1].text() and "0.664 B" in figs[1].text()
    n = len(serial["out"].results["allan"]["tau_s"])
    bars = re.search(r'<path d="([^"]*)" stroke="#333" stroke-width="0.8" class="eb"/>',
                     allan_svg).group(1)
    assert bars.count("M") == n and bars.count("V") == n   # one bar per tau
    assert "drift line" in figs[0].text() and "temperature" in figs[0].text()


def test_no_allan_for_short_launch():
    cfg = copy.deepcopy(load_cfg()["random"])
    t = np.arange(5, dtype=float)
    rc = stability.random_components([(t, np.zeros(5), t), (t, np.ones(5) * 1e-6, t)], cfg)
    assert rc["allan"] is None
    assert rc["coefficients"]["bias_instability"]["value"] is None
