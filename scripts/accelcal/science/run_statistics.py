"""Statistics of the tumble runs at T0: k1 from the cycles, the stroke scatter, p's noise.

Issue 23: k1 is the scatter of the cycles' K1 at T0 (the item's scale-factor
instability, run to run), the scatter of single strokes a figure of the stand, and
the reading-to-reading noise of p is taken about the block profile each stroke and
position repeats over the cycles, with effective degrees of freedom from the
readings' autocorrelation.  Used by the measurement (k1, p values,
:mod:`accelcal.science.measure_steps`) and by their intervals
(:mod:`accelcal.uncertainty.evaluation`).  Pure functions; units in every docstring.
"""
from __future__ import annotations

import math

import numpy as np


def cycle_scale_factors(run):
    """K1 of every cycle of a run (mA/g): the mean of its FS and BS strokes' K1.

    The least-squares solve is linear in the position means, so the solve of a
    cycle's two strokes together is the mean of their per-stroke solves.
    Strokes are stored FS, BS per cycle (:func:`accelcal.science.tumble_runs.solve_run`).

    Parameters
    ----------
    run : dict
        A solved run (``per_stroke["K1"]``: per-stroke K1, mA/g).

    Returns
    -------
    ndarray (n_cycles,), mA/g
    """
    k = np.asarray(run["per_stroke"]["K1"], float)
    return k[: 2 * (k.size // 2)].reshape(-1, 2).mean(axis=1)


def relative_scatter(groups):
    """Pooled relative standard deviation of values about each group's mean.

    Parameters
    ----------
    groups : list of 1-D arrays
        Values (any unit) of each group (e.g. per-cycle K1 of each T0 run).

    Returns
    -------
    (sigma, nu) : float (relative, 1), int (sum of n_g - 1); (nan, 0) without dof.
    """
    dev = [(np.asarray(g, float) - np.mean(g)) / np.mean(g) for g in groups if len(g) > 1]
    nu = sum(d.size - 1 for d in dev)
    if nu <= 0:
        return float("nan"), 0
    return float(np.sqrt(sum(float(d @ d) for d in dev) / nu)), int(nu)


def reading_noise(blocks):
    """Reading-to-reading noise of position blocks and its effective degrees of freedom.

    Each block's deviations from its own mean are taken about the mean profile
    of the blocks sharing its group (the same stroke and position in every
    cycle of a run): a settling transient that repeats in every block of the
    group is the stand's response, not noise, and drops out (issue 23: it
    biased p by +46 u in the ``settling`` scenario).  The pooled variance has
    sum (n_b - 1)(n - 1) degrees of freedom per group of n_b blocks of length
    n; the readings are correlated (1/f noise, a transient that differs from
    block to block), so the dof are divided by the variance-inflation factor
    of a sample variance, 1 + 2 sum_k (1 - k/n) rho_k^2 (Bayley & Hammersley),
    rho_k the pooled autocorrelation of the residuals up to lag n/4.

    Parameters
    ----------
    blocks : dict
        {group: list of 1-D arrays of deviations from the block mean}, any unit.

    Returns
    -------
    (sigma, nu, n_eff) : float (unit of the readings), float, float
        Pooled std, effective dof, effective number of independent readings
        (nu plus one per block); (nan, 0, 0) without dof.
    """
    res, dof = [], 0
    for devs in blocks.values():
        by_n = {}
        for d in devs:
            by_n.setdefault(len(d), []).append(np.asarray(d, float))
        for n, ds in by_n.items():
            if len(ds) < 2 or n < 2:
                continue
            D = np.stack(ds)
            res.append(D - D.mean(axis=0))
            dof += (len(ds) - 1) * (n - 1)
    if dof <= 0:
        return float("nan"), 0.0, 0.0
    ss = sum(float(np.sum(E * E)) for E in res)
    sigma = math.sqrt(ss / dof)
    nmin = min(E.shape[1] for E in res)
    f = 1.0
    if ss > 0:
        for k in range(1, max(nmin // 4, 1) + 1):
            rk = sum(float(np.sum(E[:, :-k] * E[:, k:])) for E in res) / ss
            f += 2.0 * (1.0 - k / nmin) * rk * rk
    nu = dof / f
    return sigma, nu, nu + sum(E.shape[0] for E in res)


def t0_statistics(runs, T0_C, R_ohm):
    """Statistics of the tumble runs at T0 behind k1, p and the stroke scatter.

    Parameters
    ----------
    runs : list of dict
        Solved runs (:func:`accelcal.science.tumble_runs.solve_run`, drift-corrected).
    T0_C : float
        Reference temperature, degC (runs within 0.5 degC of their setpoint).
    R_ohm : float
        Sense resistor, ohm (readings V -> mA).

    Returns
    -------
    dict
        ``k1_sigma`` (relative) and ``k1_nu``: scatter of the cycles' K1 about
        their run's mean, pooled over the T0 runs (the item's scale-factor
        instability, run to run); ``stroke_sigma``, ``stroke_nu``: the same
        between single strokes (the stand's figure); ``noise_mA``, ``noise_nu``,
        ``noise_n_eff``: the reading-to-reading noise (:func:`reading_noise`).
    """
    t0 = [r for r in runs if abs(r["setpoint_C"] - T0_C) < 0.5]
    out = {}
    out["k1_sigma"], out["k1_nu"] = relative_scatter([cycle_scale_factors(r) for r in t0])
    out["stroke_sigma"], out["stroke_nu"] = relative_scatter(
        [np.asarray(r["per_stroke"]["K1"], float) for r in t0])
    blocks = {(i, g): d for i, r in enumerate(t0)
              for g, d in (r.get("noise_blocks_V") or {}).items()}
    s, nu, neff = reading_noise(blocks)
    if nu <= 0:      # a record without block deviations (older callers): the pooled noise
        s = float(np.sqrt(np.mean([r["noise_mA"] ** 2 for r in t0]))) * R_ohm / 1e3 \
            if t0 else float("nan")
        nu = float(sum(int(np.sum(np.asarray(r["n_readings"]) - 1)) for r in t0))
        neff = nu
    out["noise_mA"], out["noise_nu"], out["noise_n_eff"] = s / R_ohm * 1e3, nu, neff
    return out
