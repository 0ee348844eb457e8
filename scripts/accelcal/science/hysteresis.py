"""Temperature hysteresis of the bias from the thermal ramp (``thermal/ramp.csv``).

The ramp holds the accelerometer in position 3 of mount OA while the chamber
goes from T0 up to the maximum, down to the minimum and back to T0.  The bias
(g) is plotted against temperature; heating and cooling legs form a loop.

hT is the **full width** of the loop: the largest separation, at the same
temperature, between a heating and a cooling branch, after the readout noise
has been averaged out.  Procedure:

1. split the record into monotonic legs of the (smoothed) temperature;
   readings where the chamber dwells (|dT/dt| below ``dwell_fraction`` of
   the typical ramp rate) belong to no leg;
2. in each leg, average bias and temperature over temperature bins of
   ``bin_C`` (at least ``min_per_bin`` readings), which averages the white
   readout noise;
3. interpolate every leg's (mean T, mean bias) curve onto a common grid of
   bin centres, within the leg's own temperature range only (no
   extrapolation); interpolating against the bin's mean temperature removes,
   to first order, the effect of the bias temperature slope inside a bin;
4. hT = max over (heating leg, cooling leg) pairs and grid temperatures
   covered by both of |b_cooling - b_heating|.
"""
from __future__ import annotations

import numpy as np


def _smooth(x, k):
    """Centred moving average of odd length ``k`` (edges: shrinking window)."""
    x = np.asarray(x, dtype=float)
    if k <= 1 or x.size < 3:
        return x.copy()
    k = min(k | 1, x.size if x.size % 2 else x.size - 1)
    c = np.cumsum(np.concatenate([[0.0], x]))
    h = k // 2
    i = np.arange(x.size)
    lo = np.maximum(i - h, 0)
    hi = np.minimum(i + h + 1, x.size)
    return (c[hi] - c[lo]) / (hi - lo)


def split_legs(time_s, temp_C, smooth_n=None, dwell_fraction=0.1, min_span_C=1.0):
    """Monotonic temperature legs of a ramp.

    Parameters
    ----------
    time_s, temp_C : array_like
        Reading times (s) and chamber temperatures (degC).
    smooth_n : int, optional
        Moving-average length (readings) applied to the temperature before
        the direction is taken; default ``max(5, n // 200)``.
    dwell_fraction : float
        Readings whose |dT/dt| is below this fraction of the median |dT/dt|
        are dwell, on no leg.
    min_span_C : float
        Legs spanning less than this (degC) are dropped (turn-around chatter).

    Returns
    -------
    list of dict
        ``index`` (reading indices, ndarray), ``direction`` (+1 heating,
        -1 cooling), ``T_min_C``, ``T_max_C``.
    """
    t = np.asarray(time_s, dtype=float)
    T = np.asarray(temp_C, dtype=float)
    if T.size < 3:
        return []
    k = smooth_n or max(5, T.size // 200)
    Ts = _smooth(T, k)
    rate = np.gradient(Ts, t)
    typical = np.median(np.abs(rate[np.abs(rate) > 0])) if np.any(rate != 0) else 0.0
    d = np.where(np.abs(rate) > dwell_fraction * typical, np.sign(rate), 0).astype(int)
    legs = []
    start = 0
    for i in range(1, d.size + 1):
        if i == d.size or d[i] != d[start]:
            if d[start] != 0:
                idx = np.arange(start, i)
                span = T[idx].max() - T[idx].min()
                if span >= min_span_C:
                    legs.append({"index": idx, "direction": int(d[start]),
                                 "T_min_C": float(T[idx].min()),
                                 "T_max_C": float(T[idx].max())})
            start = i
    return legs


def branch(temp_C, bias_g, edges_C, min_per_bin):
    """Bin-averaged branch of one leg.

    Parameters
    ----------
    temp_C, bias_g : array_like
        Temperature (degC) and bias (g) of each reading of the leg.
    edges_C : array_like
        Bin edges, degC.
    min_per_bin : int
        Fewest readings a bin must hold to be kept.

    Returns
    -------
    (T_mean_C, b_mean_g, count) : ndarrays over the bins with at least
        ``min_per_bin`` readings, sorted by temperature.
    """
    T = np.asarray(temp_C, dtype=float)
    b = np.asarray(bias_g, dtype=float)
    nb = len(edges_C) - 1
    i = np.clip(np.digitize(T, edges_C) - 1, 0, nb - 1)
    cnt = np.bincount(i, minlength=nb)
    sT = np.bincount(i, weights=T, minlength=nb)
    sb = np.bincount(i, weights=b, minlength=nb)
    ok = cnt >= min_per_bin
    return sT[ok] / cnt[ok], sb[ok] / cnt[ok], cnt[ok]


def _leg_curves(legs, T, b, edges, grid, m):
    """Each leg's bin curve on ``grid`` (NaN outside its range) and its noise variances.

    Returns (list of ndarrays, g; list of the variance of a bin mean per leg, g^2).
    """
    curves, var = [], []
    for leg in legs:
        idx = leg["index"]
        Tm, bm, cnt = branch(T[idx], b[idx], edges, m)
        y = np.full(grid.size, np.nan)
        if Tm.size >= 2:
            inside = (grid >= Tm[0]) & (grid <= Tm[-1])
            y[inside] = np.interp(grid[inside], Tm, bm)
        elif Tm.size == 1:
            y[np.argmin(np.abs(grid - Tm[0]))] = bm[0]
        curves.append(y)
        # readout scatter of this leg about its own smoothed branch
        if Tm.size >= 2:
            r = b[idx] - np.interp(T[idx], Tm, bm)
            var.append(float(np.var(r, ddof=1)) / float(np.median(cnt)))
    return curves, var


def hysteresis(time_s, bias_g, temp_C, T0, cfg, bin_temp_C=None):
    """Full width hT of the temperature hysteresis loop of the bias, g.

    Parameters
    ----------
    time_s : array_like
        Reading times, s.
    bias_g : array_like
        Bias (position 3 output converted to g with K1 at each reading's
        temperature), g.
    temp_C : array_like
        Chamber temperature, degC.
    T0 : float
        Reference temperature, degC (anchors the bin grid).
    cfg : dict
        ``hysteresis`` config: ``bin_C`` (degC), ``min_per_bin``; optional
        ``dwell_fraction``, ``smooth_n``.
    bin_temp_C : array_like, optional
        Temperatures the bias is binned against (the item's, corrected for its
        thermal lag: :func:`item_temperature`); default ``temp_C``.  The legs
        are always taken from the chamber sensor's ``temp_C``.

    Returns
    -------
    dict
        ``entry`` (results.json hT), ``grid_C`` (common temperatures, degC),
        ``legs`` (list of {direction, T_C, bias_g}: each leg on the grid,
        NaN outside its range), ``width_g`` (separation of the widest pair on
        the grid), ``at_C`` (temperature of the maximum), ``pair`` (leg
        indices), ``noise_g`` (standard uncertainty of a bin-mean difference
        from the within-bin scatter, g).
    """
    T = np.asarray(temp_C, dtype=float)
    b = np.asarray(bias_g, dtype=float)
    w = float(cfg["bin_C"])
    m = int(cfg.get("min_per_bin", 3))
    legs = split_legs(time_s, T, smooth_n=cfg.get("smooth_n"),
                      dwell_fraction=cfg.get("dwell_fraction", 0.1), min_span_C=w)
    if bin_temp_C is not None:
        T = np.asarray(bin_temp_C, dtype=float)
    none = {"entry": {"value": None, "unit": "g", "U": None, "k": None,
                      "reason": "thermal ramp has no temperature covered by both a heating "
                                "and a cooling leg"}, "legs": [], "grid_C": []}
    if not legs:
        return none
    lo = T0 + np.floor((T.min() - T0) / w) * w
    edges = np.arange(lo, T.max() + w, w)
    if edges.size < 2:
        return none
    grid = 0.5 * (edges[1:] + edges[:-1])
    curves, var = _leg_curves(legs, T, b, edges, grid, m)
    best = (-1.0, None, None, None)
    for i, li in enumerate(legs):
        for j, lj in enumerate(legs):
            if li["direction"] != 1 or lj["direction"] != -1:
                continue
            sep = np.abs(curves[j] - curves[i])
            if np.any(np.isfinite(sep)):
                k = int(np.nanargmax(sep))
                if sep[k] > best[0]:
                    best = (float(sep[k]), (i, j), float(grid[k]),
                            float(curves[j][k] - curves[i][k]))
    out_legs = [{"direction": "heating" if lg["direction"] == 1 else "cooling",
                 "T_C": grid.tolist(), "bias_g": c.tolist()} for lg, c in zip(legs, curves)]
    if best[1] is None:
        return {**none, "legs": out_legs, "grid_C": grid.tolist()}
    note = (f"largest heating/cooling separation at {best[2]:.1f} degC "
            f"(bins of {w:g} degC)")
    return {"entry": {"value": best[0], "unit": "g", "U": None, "k": None, "note": note},
            "grid_C": grid.tolist(), "legs": out_legs, "width_g": best[0],
            "pair": list(best[1]), "at_C": best[2],
            # cooling minus heating: the sign of each branch's offset from the centre
            "signed_width_g": best[3],
            "noise_g": float(np.sqrt(2.0 * np.mean(var))) if var else None}


# --------------------------------------------------------------------------------------
# the item's thermal lag (issue 23): the item follows the chamber sensor with a time
# constant tau; on a ramp at rate r its bias is read about r*tau behind, which opens a
# loop of lambdaT*tau*(|r_heat| + |r_cool|) that is not hysteresis
# --------------------------------------------------------------------------------------

def item_temperature(time_s, temp_C, tau_s):
    """Temperature of an item following the sensor's with a first-order lag ``tau_s``.

    Exact for a sensor temperature linear between readings:
    y_i = T_i - r_i*tau + (y_{i-1} - T_{i-1} + r_i*tau) * exp(-dt/tau), r_i the
    slope between readings i-1 and i; y_0 = T_0 (the item settled at the start).

    Parameters
    ----------
    time_s, temp_C : array_like
        Reading times (s) and sensor temperatures (degC).
    tau_s : float
        Time constant, s (0: the sensor's temperature itself).

    Returns
    -------
    ndarray
        Item temperature at each reading, degC.
    """
    t = np.asarray(time_s, dtype=float)
    T = np.asarray(temp_C, dtype=float)
    if tau_s <= 0 or T.size < 2:
        return T.copy()
    dt = np.diff(t)
    e = np.exp(-dt / tau_s)
    g = tau_s / dt * (1.0 - e)               # y_i = (1-g) T_i + (g-e) T_{i-1} + e y_{i-1}
    a, c = 1.0 - g, g - e
    if np.ptp(dt) <= 1e-9 * dt[0]:           # regular sampling: one IIR filter
        from scipy.signal import lfilter

        x = a[0] * T[1:] + c[0] * T[:-1]
        y, _ = lfilter([1.0], [1.0, -e[0]], x, zi=[e[0] * T[0]])
        return np.concatenate([T[:1], y])
    y = np.empty_like(T)
    y[0] = T[0]
    for i in range(1, T.size):
        y[i] = a[i - 1] * T[i] + c[i - 1] * T[i - 1] + e[i - 1] * y[i - 1]
    return y


def rate_classes(time_s, temp_C, smooth_n=None, min_n=20):
    """Ramp-rate class of every reading: (signed class id or 0, median |rate| per class).

    Readings are grouped by the magnitude of the smoothed dT/dt in steps of 20 %
    (log scale) and by direction; classes with fewer than ``min_n`` readings, and
    dwell, get 0.  Returns (ndarray of int class ids, {id: median |rate| degC/s}).

    Parameters
    ----------
    time_s : array_like
        Reading times, s.
    temp_C : array_like
        Chamber temperature at each reading, degC.
    smooth_n : int, optional
        Width (readings) of the smoothing before dT/dt; default max(5, n // 200).
    min_n : int
        Fewest readings of a class (raised to 5 % of the moving readings), default 20.

    Returns
    -------
    (ids, rates) : (ndarray of int, dict)
        Class id of every reading (+ heating, - cooling, 0 dwell or too small a
        class); {class id: median |dT/dt| of its readings, degC/s}.
    """
    t = np.asarray(time_s, dtype=float)
    T = np.asarray(temp_C, dtype=float)
    k = smooth_n or max(5, T.size // 200)
    r = np.gradient(_smooth(T, k), t)
    typical = np.median(np.abs(r[r != 0])) if np.any(r != 0) else 0.0
    moving = np.abs(r) > 0.1 * typical
    mag = np.zeros(T.size, dtype=int)
    mag[moving] = np.round(np.log(np.abs(r[moving])) / np.log(1.2)).astype(int)
    ids = np.where(moving, np.sign(r).astype(int) * (1000 + mag), 0)
    rates = {}
    # a class must be a ramp of its own: the turn-arounds and a change of rate pass
    # through intermediate rates for a few readings, where the loop is not saturated
    min_n = max(min_n, int(0.05 * np.count_nonzero(moving)))
    for c in np.unique(ids[ids != 0]):
        sel = ids == c
        if sel.sum() < min_n:
            ids[sel] = 0
        else:
            rates[int(c)] = float(np.median(np.abs(r[sel])))
    return ids, rates


def _lag_residuals(tau_s, t, b, T, classes, rates, edges, min_per_bin, skip, to_bias=None):
    """Differences between same-direction branches at different rates, lag ``tau_s``.

    Returns an ndarray of the bin-curve differences, g (NaN where a bin is missing).
    """
    Ti = item_temperature(t, T, tau_s)
    if to_bias is not None:
        b = to_bias(Ti)
    curves = {}
    grid = 0.5 * (edges[1:] + edges[:-1])
    for c in rates:
        sel = (classes == c) & ~skip
        if sel.sum() < min_per_bin:
            continue
        # bin means interpolated at the bin centres (as hysteresis() does): the bias
        # slope inside a bin does not enter the comparison of two classes
        Tm, bm, _ = branch(Ti[sel], b[sel], edges, min_per_bin)
        y = np.full(grid.size, np.nan)
        if Tm.size >= 2:
            inside = (grid >= Tm[0]) & (grid <= Tm[-1])
            y[inside] = np.interp(grid[inside], Tm, bm)
        curves[c] = y
    out = []
    cs = sorted(curves)
    for x, c1 in enumerate(cs):
        for c2 in cs[x + 1:]:
            if np.sign(c1) != np.sign(c2) or max(rates[c1], rates[c2]) < 1.2 * min(
                    rates[c1], rates[c2]):
                continue
            out.append(curves[c1] - curves[c2])
    return np.concatenate(out) if out else np.zeros(0)


def estimate_lag(time_s, bias_g, temp_C, cfg, to_bias=None):
    """The item's thermal lag from a ramp at two or more rates, or None with one rate.

    At the right lag the branches of one direction coincide whatever the rate
    (a lag shifts a branch by lambdaT * r * tau, hysteresis does not depend on r):
    tau minimises the squared differences, in bins of the lag-corrected item
    temperature, between the branches of each direction at different rates.
    Readings before the first turn-around are left out (the first leg starts from
    the item's stored state, which no other leg shares), and so are readings within
    ``lag_exclude_C`` (default 30 degC) of their leg's start (the loop is not
    saturated there, and differently at each rate).  u(tau) from the
    curvature of the sum of squares (Gauss-Newton, residual variance from the fit).

    Parameters
    ----------
    time_s, bias_g, temp_C : array_like
        The ramp (s, g, degC).
    cfg : dict
        ``hysteresis`` config: ``bin_C``, ``min_per_bin``, optional
        ``lag_max_s`` (upper end of the search, s; default 600).
    to_bias : callable, optional
        Bias (g) from the item's temperature (degC): the output converted with the
        scale factor at the item's temperature; default ``bias_g`` as given.

    Returns
    -------
    dict or None
        ``tau_s``, ``u_tau_s`` (s), ``rates_C_per_min`` (the classes' rates),
        ``n`` (bin differences used).
    """
    t, b, T = (np.asarray(x, dtype=float) for x in (time_s, bias_g, temp_C))
    classes, rates = rate_classes(t, T, cfg.get("smooth_n"))
    mags = sorted(set(round(v, 12) for v in rates.values()))
    if len(mags) < 2 or max(mags) < 1.2 * min(mags):
        return None
    legs = split_legs(t, T, smooth_n=cfg.get("smooth_n"), min_span_C=float(cfg["bin_C"]))
    skip = np.zeros(T.size, dtype=bool)
    if len(legs) > 1:
        skip[:legs[1]["index"][0]] = True
    # near a turn-around the item's path (it turns later, and short of the sensor's
    # extreme, by a rate-dependent amount) leaves the loop unsaturated differently at
    # each rate: only readings lag_exclude_C or more from their leg's start count
    excl = float(cfg.get("lag_exclude_C", 30.0))
    for leg in legs:
        idx = leg["index"]
        skip[idx[np.abs(T[idx] - T[idx[0]]) < excl]] = True
    w = float(cfg["bin_C"])
    edges = np.arange(np.floor(T.min() / w) * w - w, T.max() + 2 * w, w)
    m = int(cfg.get("min_per_bin", 3))
    hi = float(cfg.get("lag_max_s", 600.0))

    def sse(tau):
        r = _lag_residuals(tau, t, b, T, classes, rates, edges, m, skip, to_bias)
        r = r[np.isfinite(r)]
        return float(np.mean(r * r)) if r.size else np.inf

    grid = np.linspace(0.0, hi, 61)
    j = int(np.argmin([sse(x) for x in grid]))
    from scipy.optimize import minimize_scalar

    lo_b, hi_b = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
    tau = float(minimize_scalar(sse, bounds=(lo_b, hi_b), method="bounded",
                                options={"xatol": 1e-3}).x) if hi_b > lo_b else float(grid[j])
    # Gauss-Newton standard uncertainty on a fixed set of bins
    h = max(1.0, 0.01 * hi)
    r0 = _lag_residuals(tau, t, b, T, classes, rates, edges, m, skip, to_bias)
    rp = _lag_residuals(tau + h, t, b, T, classes, rates, edges, m, skip, to_bias)
    rm = _lag_residuals(max(tau - h, 0.0), t, b, T, classes, rates, edges, m, skip, to_bias)
    ok = np.isfinite(r0) & np.isfinite(rp) & np.isfinite(rm)
    J = (rp[ok] - rm[ok]) / (tau + h - max(tau - h, 0.0))
    n = int(ok.sum())
    s2 = float(np.sum(r0[ok] ** 2)) / max(n - 1, 1)
    jj = float(J @ J)
    if not jj > 0:               # the branches do not depend on tau: nothing to estimate
        return None
    u_tau = float(np.sqrt(s2 / jj))
    return {"tau_s": tau, "u_tau_s": u_tau, "n": n,
            "rates_C_per_min": sorted({float(f"{60.0 * v:.2g}") for v in rates.values()})}


def hysteresis_with_lag(time_s, bias_g, temp_C, T0, cfg, to_bias=None):
    """hT with the item's thermal lag removed, and the lag's effect for the budget.

    The lag is estimated from the ramp when it was run at two or more rates
    (:func:`estimate_lag`); otherwise it is the configured ``thermal_lag_s``
    (the laboratory's characterisation of the item in its fixture, default 0)
    with its limit ``thermal_lag_limit_s`` (rectangular).  hT is found against
    the item's temperature (:func:`item_temperature`); the effect of u(tau) on
    hT is the change of hT over one standard uncertainty of tau.
    ``to_bias`` (callable, item temperature degC -> bias g): the output converted
    with the scale factor at the item's temperature, not the sensor's (a ramp's
    r*tau of 2 degC moves K1 by betaT*r*tau, ~9e-4, i.e. ~3 ug of a 3 mg bias,
    opposite on the two legs); default ``bias_g`` as given.

    Parameters
    ----------
    time_s : array_like
        Reading times, s.
    bias_g : array_like
        Bias at each reading (K1 at the sensor's temperature), g.
    temp_C : array_like
        Chamber sensor temperature at each reading, degC.
    T0 : float
        Reference temperature, degC (anchors the bin grid).
    cfg : dict
        ``hysteresis`` config (:func:`hysteresis`), with optional ``thermal_lag_s``
        (s, default 0) and ``thermal_lag_limit_s`` (s, default 120).
    to_bias : callable, optional
        Item temperature (degC, array) -> bias (g, array); default: ``bias_g`` as given.

    Returns
    -------
    dict
        :func:`hysteresis` result with ``lag``: ``tau_s``, ``u_tau_s`` (s),
        ``source`` ('ramp at two rates' or 'configured'), ``effect_g`` (hT
        with the correction minus hT without, g), ``u_hT_g`` (g, the effect of
        u(tau) on hT).
    """
    est = estimate_lag(time_s, bias_g, temp_C, cfg, to_bias)
    if est is not None:
        tau, u_tau, src = est["tau_s"], est["u_tau_s"], (
            "estimated from the ramp at " + ", ".join(f"{r:.2g}" for r in
                                                     est["rates_C_per_min"]) + " degC/min")
    else:
        tau = float(cfg.get("thermal_lag_s", 0.0))
        u_tau = float(cfg.get("thermal_lag_limit_s", 120.0)) / np.sqrt(3.0)
        src = (f"configured hysteresis.thermal_lag_s = {tau:g} s, limit "
               f"{float(cfg.get('thermal_lag_limit_s', 120.0)):g} s (rectangular)")
    def at_lag(x):
        """hysteresis() against the item's temperature for a lag x (s)."""
        if x <= 0:
            return hysteresis(time_s, bias_g, temp_C, T0, cfg)
        Ti = item_temperature(time_s, temp_C, x)
        return hysteresis(time_s, bias_g if to_bias is None else to_bias(Ti), temp_C, T0,
                          cfg, bin_temp_C=Ti)

    plain = hysteresis(time_s, bias_g, temp_C, T0, cfg) if tau > 0 else None
    hy = at_lag(tau)
    if hy.get("width_g") is None:
        return {**hy, "lag": {"tau_s": tau, "u_tau_s": u_tau, "source": src}}
    u_h = 0.0
    if np.isfinite(u_tau) and u_tau > 0:
        hp = at_lag(tau + u_tau)
        if hp.get("width_g") is not None:
            u_h = abs(hp["width_g"] - hy["width_g"])
    else:
        u_h = float("inf") if not np.isfinite(u_tau) else 0.0
    eff = 0.0 if plain is None or plain.get("width_g") is None else \
        hy["width_g"] - plain["width_g"]
    return {**hy, "lag": {"tau_s": tau, "u_tau_s": u_tau, "source": src,
                          "effect_g": eff, "u_hT_g": u_h}}
