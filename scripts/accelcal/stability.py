"""Random bias components (paper eq. 3) and Allan deviation of the stability launches.

All inputs are bias records already converted to g with the scale factor at
the reference temperature.  Functions share one signature style:
``f(time_s, bias_g, ...) -> value``.
"""
from __future__ import annotations

import numpy as np


def _entry(key, unit, value, reason=None):
    if value is None or not np.isfinite(value):
        return {"value": None, "unit": unit, "U": None, "k": None,
                "reason": reason or "not determined"}
    return {"value": float(value), "unit": unit, "U": None, "k": None}


def launch_repeatability(launch_means_g, tP):
    """k0L = tP * sigma_L, sigma_L the sample std (ddof 1) of launch means (g)."""
    m = np.asarray(launch_means_g, dtype=float)
    if m.size < 2:
        return float("nan"), float("nan")
    s = float(np.std(m, ddof=1))
    return tP * s, s


def drift_rate(time_s, bias_g):
    """Least-squares drift line: (slope in g/h, intercept in g)."""
    t_h = np.asarray(time_s, dtype=float) / 3600.0
    slope, icpt = np.polyfit(t_h - t_h[0], bias_g, 1)
    return float(slope), float(icpt)


def fluctuation_sigma(time_s, bias_g, window_s):
    """Std (ddof 1) of window means about the drift line (g).

    Averaging over ``window_s`` first keeps the white readout noise from
    masquerading as low-frequency fluctuation.
    """
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(bias_g, dtype=float)
    slope, icpt = drift_rate(t, y)
    r = y - (icpt + slope * (t - t[0]) / 3600.0)
    idx = np.floor((t - t[0]) / window_s).astype(int)
    n_full = int((t[-1] - t[0]) // window_s)
    if n_full < 2:
        return float("nan")
    sums = np.bincount(idx, weights=r)[:n_full]
    cnt = np.bincount(idx)[:n_full]
    means = sums[cnt > 0] / cnt[cnt > 0]
    return float(np.std(means, ddof=1))


def allan_deviation(time_s, bias_g):
    """Overlapping Allan deviation of rate data (g), octave taus up to a quarter record.

    Returns dict ``tau_s``, ``adev_g``, ``adev_lo_g``, ``adev_hi_g`` (68 %
    interval from the equivalent degrees of freedom), ``n_pairs``.
    """
    import allantools

    t = np.asarray(time_s, dtype=float)
    y = np.asarray(bias_g, dtype=float)
    dt = float(np.median(np.diff(t)))
    rate = 1.0 / dt
    n = y.size
    taus = dt * 2.0 ** np.arange(0, int(np.floor(np.log2(n / 4))) + 1)
    taus_out, adev, err, ns = allantools.oadev(y, rate=rate, data_type="freq", taus=taus)
    lo, hi = [], []
    for tau, dev in zip(taus_out, adev):
        m = int(round(tau / dt))
        try:
            edf = allantools.edf_greenhall(alpha=0, d=2, m=m, N=n, overlapping=True,
                                           modified=False)
            a, b = allantools.confidence_interval(dev=dev, edf=edf, ci=0.683)
        except Exception:  # pragma: no cover - fall back to the simple estimate
            a, b = dev * (1 - 1 / np.sqrt(n / m)), dev * (1 + 1 / np.sqrt(n / m))
        lo.append(float(a))
        hi.append(float(b))
    return {"tau_s": [float(x) for x in taus_out], "adev_g": [float(x) for x in adev],
            "adev_lo_g": lo, "adev_hi_g": hi, "n_pairs": [int(x) for x in ns]}


def random_components(launches, cfg):
    """All random bias components from the stability launches.

    Parameters
    ----------
    launches : list of (time_s, bias_g, temp_C) arrays
    cfg : dict
        ``random`` config: tP, horizon_h, window_s, eq3_factor.

    Returns
    -------
    dict with ``coefficients`` (results.json entries k0L, gammaD, k0D, k0F,
    k0_random, bias_instability), ``allan`` and ``details``.
    """
    tP = cfg["tP"]
    coeffs, det = {}, {}
    if not launches:
        for k in ("k0L", "gammaD", "k0D", "k0F", "k0_random", "bias_instability"):
            coeffs[k] = _entry(k, "g/h" if k == "gammaD" else "g", None, "no stability launches")
        return {"coefficients": coeffs, "allan": None, "details": det}
    means = [float(np.mean(b)) for _, b, _ in launches]
    k0L, sL = launch_repeatability(means, tP)
    coeffs["k0L"] = _entry("k0L", "g", k0L, "fewer than two launches")
    longest = max(range(len(launches)), key=lambda i: launches[i][0][-1] - launches[i][0][0])
    t, b, T = launches[longest]
    gD, icpt = drift_rate(t, b)
    k0D = abs(gD) * cfg["horizon_h"]
    sF = fluctuation_sigma(t, b, cfg["window_s"])
    k0F = tP * sF
    coeffs["gammaD"] = _entry("gammaD", "g/h", gD)
    coeffs["k0D"] = _entry("k0D", "g", k0D)
    coeffs["k0F"] = _entry("k0F", "g", k0F, "longest launch shorter than two windows")
    parts = [k0L, k0D, k0F]
    k0r = cfg["eq3_factor"] * np.sqrt(sum(p * p for p in parts)) if all(
        np.isfinite(p) for p in parts) else float("nan")
    coeffs["k0_random"] = _entry("k0_random", "g", k0r, "a component is missing")
    allan = allan_deviation(t, b)
    ad = np.array(allan["adev_g"])
    coeffs["bias_instability"] = _entry("bias_instability", "g", float(ad.min()) / 0.664)
    det.update(launch_means_g=means, sigmaL_g=sL, longest_launch=longest,
               drift_intercept_g=icpt, sigmaF_g=sF,
               white_noise_g_sqrt_s=float(ad[0] * np.sqrt(allan["tau_s"][0])),
               horizon_h=cfg["horizon_h"])
    return {"coefficients": coeffs, "allan": allan, "details": det}
