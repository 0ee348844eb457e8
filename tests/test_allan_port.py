"""The ported Allan deviation / EDF code and the first-order recursion against the libraries.

accelcal.allan_port (ported from AllanTools, LGPL-3.0-or-later) and
random_components.ar1_recursion replace allantools, scipy.stats and scipy.signal in
the batch path; every comparison here is bit for bit (==, signed zeros and NaN
positions included), never approximate: results.json and certificate.pdf must not
change by a byte.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import warnings

import allantools
import numpy as np
import pytest
import scipy.stats
from scipy.signal import lfilter

from accelcal import allan_port, simulate, stability
from accelcal import random_components as rcomp

FORBIDDEN = ("allantools", "scipy.stats", "scipy.signal", "scipy.interpolate",
             "scipy.integrate", "scipy.optimize")


def same(a, b):
    """Bit-for-bit equality of two floats or arrays of floats (NaNs compare equal by position,
    zeros by sign); the types must agree too."""
    assert type(a) is type(b), (type(a), type(b))
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return False
    na, nb = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(na, nb) and np.array_equal(a[~na].view(np.int64),
                                                          b[~nb].view(np.int64)))


def outcome(f, *args, **kw):
    """('ok', value) or ('raise', exception type) of ``f(*args, **kw)``, numpy warnings off."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return "ok", f(*args, **kw)
        except Exception as e:  # noqa: BLE001 - the exception type is what is compared
            return "raise", type(e)


def records(rng, n):
    """White, flicker-like (sum of AR(1) with time constants 1..10^4) and random-walk noise."""
    white = rng.normal(0.0, 1e-6, n)
    flick = np.zeros(n)
    for k in range(5):
        a = 1.0 - 10.0 ** -k
        flick += lfilter([1.0], [1.0, -a], rng.normal(0.0, 1e-6 * math.sqrt(1 - a * a + 1e-12), n))
    walk = np.cumsum(rng.normal(0.0, 1e-8, n)) + 1e-3
    return {"white": white, "flicker": flick, "walk": walk}


# ------------------------------------------------------------------------------ oadev
@pytest.mark.parametrize("n", [8, 9, 15, 64, 101, 1000, 4097, 20000])
def test_oadev_is_allantools_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for kind, y in records(rng, n).items():
        for rate in (1.0, 0.1, 8.0):
            dt = 1.0 / rate
            tau_sets = [stability.octave_taus(n, dt), stability.octave_taus(n, dt, 1.0),
                        np.array([3.0, 1.0, 7.0, 3.0, 0.4, 5.5, 13.0, 1e9]) * dt,
                        [2.0 * dt, 5.0 * dt], None, "octave", "all", "decade"]
            for taus in tau_sets:
                if isinstance(taus, str) and taus == "all" and n > 1000:
                    continue
                want = outcome(allantools.oadev, y, rate=rate, data_type="freq", taus=taus)
                got = outcome(allan_port.oadev, y, rate=rate, data_type="freq", taus=taus)
                assert want[0] == got[0], (kind, rate, taus, want, got)
                if want[0] == "raise":
                    assert want[1] is got[1]
                    continue
                for w, g in zip(want[1], got[1]):
                    assert same(w, g), (kind, n, rate, taus)


def test_oadev_trims_nans_and_takes_phase_data_as_the_library():
    rng = np.random.default_rng(3)
    y = rng.normal(0, 1e-6, 500)
    y[:3] = np.nan
    y[-2:] = np.nan
    for data_type in ("freq", "phase"):
        want = allantools.oadev(y if data_type == "freq" else np.cumsum(y[3:-2]), rate=2.0,
                                data_type=data_type, taus=[0.5, 1.0, 4.0])
        got = allan_port.oadev(y if data_type == "freq" else np.cumsum(y[3:-2]), rate=2.0,
                               data_type=data_type, taus=[0.5, 1.0, 4.0])
        for w, g in zip(want, got):
            assert same(w, g)
    assert outcome(allan_port.oadev, y, data_type="velocity")[1] is Exception


# ------------------------------------------------------------------------- the EDFs
def edf_grid():
    for alpha in (-2, -1, 0, 1, 2):
        for j in range(13):
            m = 2 ** j
            for N in sorted({3 * m - 1, 3 * m, 3 * m + 1, 3 * m + 2, 4 * m, 4 * m + 1, 5 * m + 1,
                             7 * m, 10 * m, 33 * m + 5, 1000, 10_000, 100_000}):
                if N >= 2:
                    yield alpha, m, N


def test_edf_greenhall_is_allantools_bit_for_bit_including_where_it_raises():
    raised = ok = 0
    for alpha, m, N in edf_grid():
        kw = dict(alpha=alpha, d=2, m=m, N=N, overlapping=True, modified=False)
        want = outcome(allantools.edf_greenhall, **kw)
        got = outcome(allan_port.edf_greenhall, **kw)
        assert want[0] == got[0], (alpha, m, N, want, got)
        if want[0] == "raise":
            assert want[1] is got[1], (alpha, m, N)
            raised += 1
        else:
            assert same(want[1], got[1]), (alpha, m, N, want[1], got[1])
            ok += 1
    # the grid reaches the exception (white PM at N just above 3 m) and every case
    assert raised > 0 and ok > 500
    # the other variances the port carries: modified, non-overlapping, d = 1 and 3
    for alpha, m, N in list(edf_grid())[::7]:
        for d, ov, mod in ((1, False, False), (3, True, False), (2, True, True),
                           (2, False, False)):
            kw = dict(alpha=alpha, d=d, m=m, N=N, overlapping=ov, modified=mod)
            want = outcome(allantools.edf_greenhall, **kw)
            got = outcome(allan_port.edf_greenhall, **kw)
            assert want[0] == got[0] and (same(want[1], got[1]) if want[0] == "ok"
                                          else want[1] is got[1]), kw


def test_memoised_edf_of_stability_is_the_port():
    for alpha, m, N in list(edf_grid())[::11]:
        want = outcome(allantools.edf_greenhall, alpha=alpha, d=2, m=m, N=N, overlapping=True,
                       modified=False)
        got = outcome(stability._edf_greenhall, alpha, m, N)
        assert want[0] == got[0]
        if want[0] == "ok":
            assert same(float(want[1]), got[1])


def test_edf_simple_is_allantools_bit_for_bit():
    for alpha in (2, 1, 0, -1, -2, 3):
        for m in (1, 2, 3, 16, 255, 4096):
            for N in (4, 5, 17, 3 * m + 1, 1000, 100_001):
                want = outcome(allantools.edf_simple, N, m, alpha)
                got = outcome(allan_port.edf_simple, N, m, alpha)
                assert want[0] == got[0]
                if want[0] == "ok":
                    assert same(want[1], got[1]), (alpha, m, N)
                else:
                    assert want[1] is got[1]


# -------------------------------------------------------------- chi-squared quantiles
def occurring_edfs():
    out = set()
    for alpha, m, N in edf_grid():
        k, v = outcome(allantools.edf_greenhall, alpha=alpha, d=2, m=m, N=N, overlapping=True,
                       modified=False)
        if k == "ok":
            out.add(float(v))
    for m in (1, 2, 4, 64, 1024):
        for N in (9, 100, 3601, 14401, 86401):
            out.add(float(allantools.edf_simple(N, m, 0)))
    return sorted(out, key=lambda v: (math.isnan(v), v))


def test_chi2_ppf_is_scipy_stats_bit_for_bit():
    edfs = occurring_edfs()
    assert len(edfs) > 300
    levels = []
    for ci in (stability.ONE_SIGMA_CI, allantools.ci.ONE_SIGMA_CI, 0.9, 0.95, 0.9973):
        lo = min(np.abs(ci), np.abs(ci - 1)) / 2
        levels += [lo, 1 - lo]
    for q in levels:
        for df in edfs:
            with np.errstate(all="ignore"):
                assert same(allan_port.chi2_ppf(q, df), scipy.stats.chi2.ppf(q, df)), (q, df)
    # the argument handling of rv_continuous.ppf: bad df, q at and outside [0, 1]
    for q in (0.0, 1.0, -0.1, 1.5, float("nan"), 0.5):
        for df in (0.0, -1.0, float("nan"), float("inf"), 1e-3, 2.0):
            with np.errstate(all="ignore"):
                assert same(allan_port.chi2_ppf(q, df), scipy.stats.chi2.ppf(q, df)), (q, df)


def test_confidence_interval_is_allantools_bit_for_bit():
    rng = np.random.default_rng(9)
    devs = rng.lognormal(-14, 2, 20)
    for edf in occurring_edfs()[::5]:
        for ci in (allantools.ci.ONE_SIGMA_CI, 0.95):
            for dev in devs:
                with np.errstate(all="ignore"):
                    want = allantools.confidence_interval(dev=float(dev), edf=edf, ci=ci)
                    got = allan_port.confidence_interval(float(dev), edf, ci)
                    memo = stability.confidence_interval(float(dev), edf, ci)
                assert same(want[0], got[0]) and same(want[1], got[1])
                assert same(want[0], memo[0]) and same(want[1], memo[1])
    assert allan_port.ONE_SIGMA_CI == allantools.ci.ONE_SIGMA_CI == stability.ONE_SIGMA_CI


def test_detrend_and_noise_identification_are_the_librarys():
    rng = np.random.default_rng(12)
    for kind, y in records(rng, 3000).items():
        for deg in (1, 2):
            assert same(allan_port.detrend(y, deg=deg), allantools.ci.detrend(y, deg=deg))
        for af in (1, 2, 7, 64, 100):
            want = allantools.autocorr_noise_id(y, af, data_type="freq", dmin=0, dmax=2)[0]
            assert allan_port.autocorr_noise_id_freq(y, af, dmin=0, dmax=2) == want, (kind, af)
    with pytest.raises(NotImplementedError):
        allan_port.autocorr_noise_id_freq(rng.normal(size=100), 4)


# ----------------------------------------------------- the whole Allan result, end to end
def allan_deviation_with_the_libraries(time_s, bias_g, ci=stability.ONE_SIGMA_CI):
    """stability.allan_deviation as it was written on allantools and scipy.stats."""
    dt, y, n_filled = stability.regular_series(time_s, bias_g)
    n = y.size
    rate = 1.0 / dt
    taus_out, adev, _, ns = allantools.oadev(y, rate=rate, data_type="freq",
                                             taus=stability.octave_taus(n, dt, 0.25))
    lo, hi, edfs, alphas = [], [], [], []
    alpha = 0
    for tau, dev in zip(taus_out, adev):
        m = int(round(tau * rate))
        if y.size // m >= stability.MIN_NOISE_ID_POINTS:
            try:
                alpha = int(min(2, max(-2, int(allantools.autocorr_noise_id(
                    y, m, data_type="freq", dmin=0, dmax=2)[0]))))
            except Exception:  # noqa: BLE001
                pass
        try:
            edf = float(allantools.edf_greenhall(alpha=alpha, d=2, m=m, N=n + 1,
                                                 overlapping=True, modified=False))
            a, b = allantools.confidence_interval(dev, edf, ci)
        except Exception:  # noqa: BLE001
            edf = float(allantools.edf_simple(n + 1, m, 0))
            a, b = allantools.confidence_interval(dev, edf, ci)
        lo.append(float(a))
        hi.append(float(b))
        edfs.append(edf)
        alphas.append(int(alpha))
    return {"tau_s": [float(x) for x in taus_out], "adev_g": [float(x) for x in adev],
            "adev_lo_g": lo, "adev_hi_g": hi, "edf": edfs, "noise_alpha": alphas,
            "n_pairs": [int(x) for x in ns], "n_filled": int(n_filled)}


@pytest.mark.parametrize("n", [8, 40, 600, 3600, 14400])
def test_allan_deviation_is_what_the_libraries_gave(n):
    rng = np.random.default_rng(100 + n)
    t = np.arange(n, dtype=float)
    for kind, y in records(rng, n).items():
        keep = np.ones(n, bool)
        if n > 100:
            keep[rng.choice(np.arange(1, n - 1), n // 50, replace=False)] = False
        want = allan_deviation_with_the_libraries(t[keep], y[keep])
        got = stability.allan_deviation(t[keep], y[keep])
        for key, v in want.items():
            assert json.dumps(got[key]) == json.dumps(v), (kind, key)


# ------------------------------------------------------------ the first-order recursion
def lfilter_recursion(x, rho):
    return lfilter([1.0], [1.0, -rho], x, axis=0)


def test_ar1_recursion_is_lfilter_bit_for_bit():
    rng = np.random.default_rng(4)
    for rho in (0.0, 0.3, 0.9, -0.5, 0.99):
        for n in (1, 2, 3, 4, 7, 36, 216, 1001, 30_000):
            for shape in ((n,), (n, 1), (n, 4), (n, 5)):
                x = rng.normal(0, 1e-6, shape) * (1.0 if n < 1000 else 1e3)
                want = lfilter_recursion(x, rho)
                assert same(rcomp.ar1_recursion(x, rho), want), (rho, shape)
                if n <= 1001:
                    assert same(rcomp._ar1_recursion_exact(x, rho), want), (rho, shape)


def test_ar1_recursion_at_zeros_and_non_finite_values_is_lfilter_bit_for_bit():
    # the cases where the LAPACK sweep is not provably lfilter's: exact zeros of either
    # sign (a column of ones and zeros, as in a design matrix), inf, nan, overflow, subnormal
    rng = np.random.default_rng(8)
    tiny = 5e-324
    cases = [np.zeros(10), -np.zeros(10), np.r_[-0.0, 1.0, -1.0, 0.0, 0.3, -0.3],
             np.r_[1.0, np.inf, 2.0, 3.0], np.r_[1.0, 2.0, np.nan, 4.0, 5.0],
             np.r_[1e308, 1e308, 1e308, 1e308], np.r_[tiny, -tiny, tiny, tiny, 1e-310],
             np.column_stack([np.ones(9), np.r_[0.0, np.linspace(0.1, 1, 8)]])]
    for rho in (0.3, 0.9, -0.5, 0.0):
        for x in cases:
            with np.errstate(all="ignore"):
                want = lfilter_recursion(x, rho)
                got = rcomp.ar1_recursion(x, rho)
            assert same(got, want), (rho, x)
        # a value that the recursion cancels exactly: f[1] = x[1] + rho x[0] = +0
        x = np.r_[1.0, -rho, 2.0, 3.0] if rho else np.r_[1.0, 2.0, 3.0]
        assert same(rcomp.ar1_recursion(x, rho), lfilter_recursion(x, rho))
    x = rng.normal(size=(5, 3))
    with np.errstate(all="ignore"):
        assert same(rcomp.ar1_recursion(x, float("nan")), lfilter_recursion(x, float("nan")))


def test_ar1_product_is_the_lfilter_product_bit_for_bit():
    rng = np.random.default_rng(6)
    for rho in (0.0, 0.3, 0.9, -0.5):
        for n in (1, 2, 3, 36, 216, 26_000):
            for shape in ((n,), (n, 4)):
                x = rng.normal(0, 1, shape)
                if rho == 0.0:
                    want = x.copy()
                else:
                    f = lfilter([1.0], [1.0, -rho], x, axis=0)
                    b = lfilter([1.0], [1.0, -rho], x[::-1], axis=0)[::-1]
                    want = f + b - x
                got = rcomp.ar1_product(rho)(x)
                assert same(got, want), (rho, shape)
    # and it is R x for the AR(1) correlation matrix (not only lfilter's bits)
    n, rho = 50, 0.7
    R = rho ** np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    x = rng.normal(size=(n, 3))
    np.testing.assert_allclose(rcomp.ar1_product(rho)(x), R @ x, rtol=1e-12, atol=1e-12)


def test_drift_slope_uncertainty_is_what_lfilter_gave(monkeypatch):
    rng = np.random.default_rng(2)
    cases = []
    for n in (3600, 6 * 3600, 4 * 3600 + 17):
        t = np.arange(n, dtype=float)
        b = 1e-3 + 2e-6 * t / 3600 + lfilter([1.0], [1.0, -0.999], rng.normal(0, 3e-8, n))
        cases.append((t, b))
    got = [rcomp.drift_slope_uncertainty(t, b, 100.0) for t, b in cases]

    def lfilter_product(rho):
        def prod(x):
            x = np.asarray(x, float)
            if rho == 0.0:
                return x.copy()
            f = lfilter([1.0], [1.0, -rho], x, axis=0)
            b = lfilter([1.0], [1.0, -rho], x[::-1], axis=0)[::-1]
            return f + b - x
        return prod

    monkeypatch.setattr(rcomp, "ar1_product", lfilter_product)
    want = [rcomp.drift_slope_uncertainty(t, b, 100.0) for t, b in cases]
    assert json.dumps(got) == json.dumps(want)
    assert any(g["rho"] > 0 for g in got)


# ------------------------------------------------------- a batch job imports none of them
def test_a_batch_job_imports_no_allantools_scipy_stats_or_signal(tmp_path):
    arch = tmp_path / "archive"
    simulate.write_lot(arch, "LPORT", 2, seed=5)
    code = textwrap.dedent(f"""
        import json, sys, yaml
        from pathlib import Path
        from accelcal import runner
        cfg = yaml.safe_load(Path({str(_config_path())!r}).read_text())
        cfg.setdefault("register", {{}})["enabled"] = False
        out = Path({str(tmp_path / "results" / "LPORT")!r})
        names = ["AL15-00001", "AL15-00002"]
        runner.run_chunk(Path({str(arch / "LPORT")!r}), out, names, cfg,
                         Path({str(tmp_path / "st.json")!r}))
        res = [json.loads((out / n / "results.json").read_text()) for n in names]
        print(json.dumps({{"modules": [m for m in {FORBIDDEN!r} if m in sys.modules],
                          "allan": [bool(r.get("allan", {{}}).get("adev_g")) for r in res]}}))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.loads(p.stdout.strip().splitlines()[-1])
    assert rep["allan"] == [True, True]          # the serials had an Allan deviation
    assert rep["modules"] == [], rep["modules"]


def _config_path():
    import pathlib
    return pathlib.Path(__file__).resolve().parents[1] / "config" / "config.yaml"


def test_the_module_keeps_the_lgpl_notice():
    import inspect
    head = inspect.getsource(allan_port)[:2500]
    assert "GNU Lesser General Public License" in head and "LGPL-3.0-or-later" in head
    assert "AllanTools 2024.06" in head and "https://github.com/aewallin/allantools" in head
    assert allantools.__version__ == "2024.06"
    import pathlib
    text = (pathlib.Path(allan_port.__file__).with_name("allan_port.LGPL-3.0.txt")).read_text()
    assert text.lstrip().startswith("GNU LESSER GENERAL PUBLIC LICENSE") and "Version 3" in text
