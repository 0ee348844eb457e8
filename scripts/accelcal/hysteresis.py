"""Temperature hysteresis of the bias from the thermal ramp (thermal/ramp.csv)."""
from __future__ import annotations

import numpy as np


def split_legs(temp_C):
    """Boolean mask of readings on a heating leg (smoothed temperature rising)."""
    T = np.asarray(temp_C, dtype=float)
    k = max(3, T.size // 200)
    Ts = np.convolve(T, np.ones(k) / k, mode="same")
    dT = np.gradient(Ts)
    return dT > 0


def hysteresis(time_s, bias_g, temp_C, T0, cfg):
    """Full width of the hysteresis loop of the bias, g.

    The up (heating) and down (cooling) readings are binned in temperature
    (``cfg['bin_C']``), which averages the readout noise; hT is the largest
    |down - up| separation over the bins that both legs cover.

    Returns
    -------
    dict with ``entry`` (results.json hT), ``bins_C``, ``up_g``, ``down_g``.
    """
    T = np.asarray(temp_C, dtype=float)
    b = np.asarray(bias_g, dtype=float)
    up = split_legs(T)
    w = cfg["bin_C"]
    edges = np.arange(np.floor(T.min() / w) * w, T.max() + w, w)
    centers = 0.5 * (edges[1:] + edges[:-1])
    iu = np.digitize(T[up], edges) - 1
    idn = np.digitize(T[~up], edges) - 1
    nb = centers.size
    cu = np.bincount(iu, minlength=nb)[:nb]
    cd = np.bincount(idn, minlength=nb)[:nb]
    su = np.bincount(iu, weights=b[up], minlength=nb)[:nb]
    sd = np.bincount(idn, weights=b[~up], minlength=nb)[:nb]
    m = cfg.get("min_per_bin", 3)
    ok = (cu >= m) & (cd >= m)
    mu = np.where(cu > 0, su / np.maximum(cu, 1), np.nan)
    md = np.where(cd > 0, sd / np.maximum(cd, 1), np.nan)
    if not ok.any():
        return {"entry": {"value": None, "unit": "g", "U": None, "k": None,
                          "reason": "thermal ramp has no temperature covered by both legs"}}
    sep = np.abs(md - mu)[ok]
    return {"entry": {"value": float(sep.max()), "unit": "g", "U": None, "k": None},
            "bins_C": centers.tolist(), "up_g": mu.tolist(), "down_g": md.tolist(),
            "time_s": np.asarray(time_s).tolist()[:0]}
