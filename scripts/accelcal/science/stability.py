"""Random bias components (paper eq. 3) and Allan deviation of the stability launches.

All inputs are bias records already converted to g (g_n = 9.80665 m/s^2)
with the scale factor at the reference temperature; times are in s.

Definitions (see ``docs/error-model.md``):

* ``k0L = tP * sigma_L``, sigma_L the sample standard deviation (ddof 1) of
  the launch means, g;
* ``gammaD`` the least-squares slope of the longest launch, g/h, and
  ``k0D = |gammaD| * t`` for the configured horizon t, g;
* ``k0F = tP * sigma_F``, sigma_F the standard deviation (ddof 1) of the
  window means of the deviations from the drift line, g;
* ``k0_random = f * sqrt(k0L^2 + k0D^2 + k0F^2)`` (eq. 3, f = 0.5 by default);
* the overlapping Allan deviation of the longest launch as rate
  (``data_type="freq"``) data, with equivalent-degrees-of-freedom confidence
  intervals, the bias instability (flat minimum / 0.664) and the white-noise
  (velocity random walk) coefficient read at tau = 1 s.

The Allan deviation, the noise identification and the equivalent degrees of
freedom are the pinned AllanTools' (``allantools.oadev``, ``allantools.ci``),
imported at the first Allan curve of a process (the import costs ≈ 0.45 s of
scipy modules; a job that computes none never pays it).
"""
from __future__ import annotations

import functools
import math

import numpy as np

#: 1-sigma confidence level of the Allan intervals, erf(1/sqrt 2).
ONE_SIGMA_CI = math.erf(1.0 / math.sqrt(2.0))
#: Allan deviation of flicker (1/f) bias at its flat floor: sigma = 0.664 * B.
FLICKER_FLOOR = 0.664
#: Minimum number of tau-averages for lag-1 autocorrelation noise identification.
MIN_NOISE_ID_POINTS = 30
G_N_M_S2 = 9.80665


def _entry(unit, value, reason=None, note=None):
    """results.json entry; null value with ``reason`` when not finite."""
    if value is None or not np.isfinite(value):
        return {"value": None, "unit": unit, "U": None, "k": None,
                "reason": reason or "not determined"}
    e = {"value": float(value), "unit": unit, "U": None, "k": None}
    if note:
        e["note"] = note
    return e


def launch_repeatability(launch_means_g, tP):
    """Launch-to-launch repeatability.

    Parameters
    ----------
    launch_means_g : array_like
        Mean bias of each launch, g.
    tP : float
        Student factor (2.7..3).

    Returns
    -------
    (k0L, sigma_L) : (float, float)
        ``tP * sigma_L`` and sigma_L = std(ddof=1) of the means, both g;
        NaN for fewer than two launches.
    """
    m = np.asarray(launch_means_g, dtype=float)
    if m.size < 2:
        return float("nan"), float("nan")
    s = float(np.std(m, ddof=1))
    return tP * s, s


def drift_rate(time_s, bias_g):
    """Least-squares drift line through one launch.

    Parameters
    ----------
    time_s, bias_g : array_like
        Reading times (s) and bias (g).

    Returns
    -------
    (slope, intercept) : (float, float)
        Slope gammaD in g/h; intercept in g at the first reading ``time_s[0]``.
    """
    t_h = np.asarray(time_s, dtype=float) / 3600.0
    slope, icpt = np.polyfit(t_h - t_h[0], np.asarray(bias_g, dtype=float), 1)
    return float(slope), float(icpt)


def window_means(time_s, values, window_s):
    """Means of ``values`` over consecutive full windows of ``window_s`` seconds.

    Windows start at ``time_s[0]``; a trailing partial window is dropped.

    Returns
    -------
    ndarray
        One mean per non-empty full window (unit of ``values``).
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    n_full = int((t[-1] - t[0] + _sample_interval(t)) // window_s)
    if n_full < 1:
        return np.array([])
    idx = np.floor((t - t[0]) / window_s).astype(int)
    keep = idx < n_full
    sums = np.bincount(idx[keep], weights=v[keep], minlength=n_full)
    cnt = np.bincount(idx[keep], minlength=n_full)
    return sums[cnt > 0] / cnt[cnt > 0]


def fluctuation_sigma(time_s, bias_g, window_s):
    """sigma_F: std (ddof 1) of window means of the deviations from the drift line, g.

    Averaging over ``window_s`` first keeps the white readout noise from
    masquerading as low-frequency fluctuation (its contribution falls as
    1/sqrt(readings per window)).  NaN with fewer than two full windows.
    """
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(bias_g, dtype=float)
    slope, icpt = drift_rate(t, y)
    r = y - (icpt + slope * (t - t[0]) / 3600.0)
    means = window_means(t, r, window_s)
    if means.size < 2:
        return float("nan")
    return float(np.std(means, ddof=1))


def _sample_interval(t):
    d = np.diff(np.asarray(t, dtype=float))
    return float(np.median(d)) if d.size else 1.0


def regular_series(time_s, values):
    """Place a record on its regular sample grid.

    The sample interval is the median time step.  Readings dropped at ingest
    (overload codes, out-of-range) leave holes; they are filled by linear
    interpolation in time so that the Allan estimator sees evenly spaced data.

    Returns
    -------
    (dt_s, y, n_filled) : (float, ndarray, int)
        Sample interval (s), regular series, number of filled samples.

    Raises
    ------
    ValueError
        If the times are not (close to) integer multiples of the interval.
    """
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(values, dtype=float)
    dt = _sample_interval(t)
    k = (t - t[0]) / dt
    ki = np.rint(k).astype(int)
    if np.any(np.abs(k - ki) > 0.25) or np.any(np.diff(ki) <= 0):
        raise ValueError("record is not sampled on a regular time grid")
    n = int(ki[-1]) + 1
    if n == y.size:
        return dt, y, 0
    full = np.interp(np.arange(n), ki, y)
    return dt, full, int(n - y.size)


def octave_taus(n, dt_s, max_fraction=0.25):
    """Octave averaging times dt * 2^j up to ``max_fraction`` of the record length, s."""
    m_max = max(1, int(math.floor(n * max_fraction)))
    return dt_s * 2.0 ** np.arange(0, int(math.floor(math.log2(m_max))) + 1)


def _noise_alpha(y, m, last):
    """Power-law noise exponent alpha (frequency data) at averaging factor m.

    Lag-1 autocorrelation identification (allantools.autocorr_noise_id, Riley
    2004) where at least MIN_NOISE_ID_POINTS averages exist, else the last
    identified value (white FM, alpha = 0, when none); clipped to -2..2.
    """
    if y.size // m < MIN_NOISE_ID_POINTS:
        return last
    try:
        a = int(_allantools().ci.autocorr_noise_id(y, int(m), data_type="freq", dmin=0,
                                                   dmax=2)[0])
    except Exception:  # noqa: BLE001 - identification failure: keep the last
        return last
    return int(min(2, max(-2, a)))


def _allantools():
    """The ``allantools`` module, imported at the first use (its scipy imports, ≈ 0.45 s)."""
    import allantools

    return allantools


@functools.lru_cache(maxsize=4096)
def _edf_greenhall(alpha, m, N):
    """``allantools.edf_greenhall`` of the overlapping ADEV (d = 2), memoised.

    A pure function of three integers that costs ≈ 0.3 ms (Greenhall's sums in
    Python) and takes the same few values for every launch of a lot's serials.
    An exception (no EDF for that noise type) is raised again on every call.
    """
    return float(_allantools().ci.edf_greenhall(alpha=alpha, d=2, m=m, N=N,
                                                overlapping=True, modified=False))


def confidence_interval(dev, edf, ci=ONE_SIGMA_CI):
    """Chi-squared confidence interval of an Allan deviation (NIST SP1065 eq. 45).

    Parameters
    ----------
    dev : float
        Allan deviation, in the unit of the data (g here).
    edf : float
        Equivalent degrees of freedom of ``dev``.
    ci : float
        Confidence level (default 1 sigma, 0.683).

    Returns
    -------
    (lo, hi) : (float, float)
        ``allantools.confidence_interval(dev, edf, ci)``, in the unit of ``dev``.
    """
    return _allantools().confidence_interval(dev, edf, ci)


def allan_deviation(time_s, bias_g, taus_s=None, ci=ONE_SIGMA_CI, max_fraction=0.25):
    """Overlapping Allan deviation of a bias record treated as rate (frequency) data.

    Parameters
    ----------
    time_s : array_like
        Reading times, s (regular grid; holes are interpolated, see
        :func:`regular_series`).
    bias_g : array_like
        Bias, g.  Passed to ``allantools.oadev(..., data_type="freq")``
        (the pinned AllanTools): the
        library's default (``"phase"``) would treat the bias as a time error
        and give a different, wrong curve.
    taus_s : array_like, optional
        Averaging times, s.  Default: octaves tau0 * 2^j up to a quarter of
        the record.
    ci : float
        Confidence level of the intervals (default 1 sigma, 0.683).

    Returns
    -------
    dict
        ``tau_s`` (s), ``adev_g`` (g), ``adev_lo_g`` / ``adev_hi_g`` (g,
        confidence interval from Greenhall's equivalent degrees of freedom
        ``edf`` with the noise type ``noise_alpha`` identified per tau),
        ``n_pairs``, ``ci``, ``sample_interval_s``, ``n_samples``,
        ``n_filled``, ``data_type``; ``None`` when the record is too short
        (fewer than 8 samples).
    """
    dt, y, n_filled = regular_series(time_s, bias_g)
    n = y.size
    if n < 8:
        return None
    rate = 1.0 / dt
    if taus_s is None:
        taus_s = octave_taus(n, dt, max_fraction)
    taus_out, adev, _err, ns = _allantools().oadev(y, rate=rate, data_type="freq",
                                                     taus=np.asarray(taus_s, dtype=float))
    lo, hi, edfs, alphas = [], [], [], []
    alpha = 0
    for tau, dev in zip(taus_out, adev):
        m = int(round(tau * rate))
        alpha = _noise_alpha(y, m, alpha)
        try:
            # N counts phase points: n frequency samples are n + 1 phase points
            edf = _edf_greenhall(alpha, m, n + 1)
            a, b = confidence_interval(dev, edf, ci)
        except Exception:  # noqa: BLE001 - fall back to the white-FM simple EDF
            edf = float(_allantools().ci.edf_simple(n + 1, m, 0))
            a, b = confidence_interval(dev, edf, ci)
        lo.append(float(a))
        hi.append(float(b))
        edfs.append(edf)
        alphas.append(int(alpha))
    return {"tau_s": [float(x) for x in taus_out], "adev_g": [float(x) for x in adev],
            "adev_lo_g": lo, "adev_hi_g": hi, "edf": edfs, "noise_alpha": alphas,
            "n_pairs": [int(x) for x in ns], "ci": float(ci),
            "sample_interval_s": dt, "n_samples": int(n), "n_filled": int(n_filled),
            "data_type": "freq", "estimator": "overlapping Allan deviation (allantools.oadev)"}


def noise_terms(allan):
    """Noise terms read off an Allan curve.

    White noise (velocity random walk): on the -1/2 slope, sigma(tau) =
    N / sqrt(tau), so N = sigma(1 s) * sqrt(1 s), in g*sqrt(s) = g/sqrt(Hz).
    It is read at tau = 1 s when that tau is on the curve, else the -1/2 line
    through the point nearest to 1 s (log scale) is evaluated at 1 s.

    Bias instability: the flat minimum of the curve divided by 0.664 (the
    flicker floor sigma = 0.664 B), g.  If the minimum is at the longest
    tau the floor is not resolved and the value is an upper bound (flagged).

    Returns
    -------
    dict
        ``white_noise_g_per_sqrt_Hz``, ``white_noise_tau_s`` (tau read),
        ``white_noise_m_s_per_sqrt_h`` (same, in m/s/sqrt(h)),
        ``bias_instability_g``, ``adev_min_g``, ``adev_min_tau_s``,
        ``floor_resolved`` (bool).
    """
    tau = np.asarray(allan["tau_s"], dtype=float)
    ad = np.asarray(allan["adev_g"], dtype=float)
    j = int(np.argmin(np.abs(np.log(tau))))
    N = float(ad[j] * np.sqrt(tau[j]))
    i = int(np.argmin(ad))
    return {
        "white_noise_g_per_sqrt_Hz": N,
        "white_noise_tau_s": float(tau[j]),
        "white_noise_m_s_per_sqrt_h": N * G_N_M_S2 * 60.0,
        "bias_instability_g": float(ad[i] / FLICKER_FLOOR),
        "adev_min_g": float(ad[i]),
        "adev_min_tau_s": float(tau[i]),
        "floor_resolved": bool(i < tau.size - 1),
    }


def launch_means(launches, window_s=None):
    """Mean bias of each launch over a common initial window (g).

    Every launch is averaged over the same time after power-on, ``window_s``
    (s; None: the shortest launch's duration), so that the drift within the
    long launch does not masquerade as launch-to-launch non-repeatability.

    Returns
    -------
    (list of float, float)
        The means (g) and the window used (s).
    """
    if window_s is None:
        window_s = min(float(t[-1] - t[0]) for t, _, _ in launches)
    means = []
    for t, b, _ in launches:
        sel = (t - t[0]) <= window_s
        means.append(float(np.mean(np.asarray(b)[sel])))
    return means, float(window_s)


def longest_launch(launches):
    """Index of the longest launch (by time span; the first on ties)."""
    return max(range(len(launches)),
               key=lambda i: (launches[i][0][-1] - launches[i][0][0], -i))


def random_components(launches, cfg):
    """All random bias components from the stability launches.

    Parameters
    ----------
    launches : list of (time_s, bias_g, temp_C) arrays
        Each launch in s, g, degC.
    cfg : dict
        ``random`` config: ``tP``, ``horizon_h`` (h), ``window_s`` (s),
        ``eq3_factor``; optional ``allan_ci`` (confidence level) and
        ``allan_max_fraction`` (longest tau as a fraction of the record).

    Returns
    -------
    dict
        ``coefficients`` (results.json entries k0L, gammaD, k0D, k0F,
        k0_random, bias_instability), ``allan`` (curve plus the noise terms,
        for results.json) and ``details``.
    """
    tP = cfg["tP"]
    coeffs, det = {}, {}
    units = {"gammaD": "g/h"}
    if not launches:
        for k in ("k0L", "gammaD", "k0D", "k0F", "k0_random", "bias_instability"):
            coeffs[k] = _entry(units.get(k, "g"), None, "no stability launches")
        return {"coefficients": coeffs, "allan": None, "details": det}
    means, window = launch_means(launches, cfg.get("launch_window_s"))
    k0L, sL = launch_repeatability(means, tP)
    coeffs["k0L"] = _entry("g", k0L, "fewer than two launches")
    longest = longest_launch(launches)
    t, b, T = launches[longest]
    gD, icpt = drift_rate(t, b)
    k0D = abs(gD) * cfg["horizon_h"]
    sF = fluctuation_sigma(t, b, cfg["window_s"])
    k0F = tP * sF
    coeffs["gammaD"] = _entry("g/h", gD)
    coeffs["k0D"] = _entry("g", k0D, note=f"|gammaD| * {cfg['horizon_h']:g} h")
    coeffs["k0F"] = _entry("g", k0F, "longest launch shorter than two fluctuation windows")
    parts = [k0L, k0D, k0F]
    f = cfg["eq3_factor"]
    k0r = f * math.sqrt(sum(p * p for p in parts)) if all(np.isfinite(parts)) else float("nan")
    coeffs["k0_random"] = _entry("g", k0r, "a component of eq. 3 is missing",
                                 note=f"eq. 3 with factor {f:g} at t = {cfg['horizon_h']:g} h")
    allan = allan_deviation(t, b, ci=cfg.get("allan_ci", ONE_SIGMA_CI),
                            max_fraction=cfg.get("allan_max_fraction", 0.25))
    if allan is None:
        coeffs["bias_instability"] = _entry("g", None, "longest launch too short for the "
                                            "Allan deviation")
    else:
        nt = noise_terms(allan)
        allan.update(nt)
        allan["white_noise_unit"] = "g/sqrt(Hz)"
        note = None if nt["floor_resolved"] else (
            "Allan deviation still falling at the longest averaging time: upper bound")
        coeffs["bias_instability"] = _entry("g", nt["bias_instability_g"], note=note)
    det.update(launch_means_g=means, launch_window_s=window, sigmaL_g=sL, longest_launch=longest,
               drift_intercept_g=icpt, sigmaF_g=sF, horizon_h=cfg["horizon_h"],
               window_s=cfg["window_s"], eq3_factor=f, tP=tP,
               window_means_g=window_means(t, b - (icpt + gD * (np.asarray(t) - t[0])
                                                   / 3600.0), cfg["window_s"]).tolist())
    if allan is not None:
        det["white_noise_g_per_sqrt_Hz"] = allan["white_noise_g_per_sqrt_Hz"]
    return {"coefficients": coeffs, "allan": allan, "details": det}
