"""Robust statistics of the readings of a block: median/MAD spike rule, pooled sigma, trend.

All values in the unit of the readings (V); pure functions of numpy arrays.
"""
from __future__ import annotations

import numpy as np


def robust_keep(x, k_mad, floor):
    """Mask of readings within ``k_mad`` robust sigmas of the median.

    Parameters
    ----------
    x : ndarray
        Readings, V.
    k_mad : float
        Threshold in robust standard deviations (1.4826 * MAD).
    floor : float
        Lower bound of the robust sigma, V: the voltmeter resolution, or the
        robust sigma pooled over the whole file (so a block whose own MAD
        happens to be small does not lose honest readings, and a block of
        identical readings does not flag its last digit as a spike).
    """
    return _keep_within(np.abs(x - np.median(x)), k_mad, floor)


def _keep_within(dev, k_mad, floor):
    """:func:`robust_keep` from the absolute deviations from the median."""
    return dev <= k_mad * max(1.4826 * np.median(dev), floor)


def _deviations(blocks):
    """|x - median(x)| of each block (None for blocks of fewer than 3 readings)."""
    return [np.abs(x - np.median(x)) if x.size >= 3 else None for x in blocks]


def _pooled_sigma(devs):
    dev = [d for d in devs if d is not None]
    if not dev:
        return 0.0
    return float(1.4826 * np.median(np.concatenate(dev)))


def block_trend(t, x):
    """Change of the least-squares line across the block, V (slope * duration)."""
    if x.size < 3:
        return 0.0
    span = t.max() - t.min()
    if span <= 0:
        return 0.0
    # closed-form least-squares slope on centred data (what np.polyfit(tc, x, 1) solves)
    tc = t - t.mean()
    slope = float(np.sum(tc * (x - x.mean()))) / float(np.sum(tc * tc))
    return float(slope * span)
