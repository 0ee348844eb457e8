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


def hysteresis(time_s, bias_g, temp_C, T0, cfg):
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
    best = (-1.0, None, None)
    for i, li in enumerate(legs):
        for j, lj in enumerate(legs):
            if li["direction"] != 1 or lj["direction"] != -1:
                continue
            sep = np.abs(curves[j] - curves[i])
            if np.any(np.isfinite(sep)):
                k = int(np.nanargmax(sep))
                if sep[k] > best[0]:
                    best = (float(sep[k]), (i, j), float(grid[k]))
    out_legs = [{"direction": "heating" if lg["direction"] == 1 else "cooling",
                 "T_C": grid.tolist(), "bias_g": c.tolist()} for lg, c in zip(legs, curves)]
    if best[1] is None:
        return {**none, "legs": out_legs, "grid_C": grid.tolist()}
    note = (f"largest heating/cooling separation at {best[2]:.1f} degC "
            f"(bins of {w:g} degC)")
    return {"entry": {"value": best[0], "unit": "g", "U": None, "k": None, "note": note},
            "grid_C": grid.tolist(), "legs": out_legs, "width_g": best[0],
            "pair": list(best[1]), "at_C": best[2],
            "noise_g": float(np.sqrt(2.0 * np.mean(var))) if var else None}
