"""``np.quantile(a, q, axis=1)`` (method "linear") of long rows, the same bits, faster.

np.quantile partitions every row whole (an introselect over its N values, with the
first and last order statistics besides) for the two order statistics its linear
interpolation needs.  The Monte Carlo asks for tail quantiles of 21 quantities over
10^4 draws a batch and over every draw (up to 2 x 10^5) at the end of each serial:
docs/performance.md (2026-12-25) measured those partitions at about a fifth of a
serial's evaluation.  :func:`row_quantiles` reads a strided subsample of each row for a
threshold that must leave both order statistics on one side of it (checked by
counting: any row where it does not, or with a NaN, goes to np.quantile itself),
partitions only the values beyond it, and interpolates as numpy 2.4's ``_lerp`` does.
tests/test_mc_fast_paths.py compares it with np.quantile bit for bit.
"""
from __future__ import annotations

import math

import numpy as np

#: rows shorter than this go to np.quantile directly (nothing to gain)
MIN_LENGTH = 2048
#: every STRIDE-th value of a row makes the subsample of the thresholds
STRIDE = 16


def row_quantiles(a, q):
    """Quantiles of each row of ``a``: ``np.quantile(a, q, axis=1)``, the same bits.

    Parameters
    ----------
    a : ndarray (r, N)
        Float rows (any unit).
    q : float or sequence of float
        Probabilities, each strictly between 0 and 1.

    Returns
    -------
    ndarray
        (r,) for a scalar ``q``, (len(q), r) for a sequence, in the unit of ``a``.
    """
    a = np.asarray(a)
    qs = np.atleast_1d(np.asarray(q, dtype=float))
    r, N = a.shape if a.ndim == 2 else (0, 0)
    if (a.ndim != 2 or a.dtype != np.float64 or N < MIN_LENGTH or qs.ndim != 1
            or not np.all((qs > 0) & (qs < 1))):
        return np.quantile(a, q, axis=1)
    sub = a[:, ::STRIDE]
    m = sub.shape[1]
    # numpy's 'linear': virtual index (N - 1) q, its floor and the next, gamma the fraction
    virtual = (N - 1) * qs
    ks = np.floor(virtual).astype(np.intp)
    ranks = [_subsample_rank(int(k), N, m) for k in ks]
    part = np.partition(sub, sorted(set(ranks)), axis=1)
    out = np.empty((qs.size, r))
    for j, (k, rs) in enumerate(zip(ks, ranks)):
        lo, hi = _order_statistics(a, int(k), part[:, rs])
        out[j] = _lerp(lo, hi, float(virtual[j] - k))
    return out[0] if np.ndim(q) == 0 else out


def _subsample_rank(k, N, m):
    """Rank in the subsample of m values of a threshold below (k >= N/2) or above (k < N/2)
    the row's order statistics k and k + 1, with a margin of 6 binomial sd."""
    f = (k + 1) / N
    margin = int(math.ceil(6.0 * math.sqrt(m * f * (1.0 - f)))) + 2
    if 2 * k >= N:
        return max(int(k * m / N) - margin, 0)
    return min(int(math.ceil((k + 2) * m / N)) + margin, m - 1)


def _order_statistics(a, k, t):
    """Order statistics k and k + 1 (ascending) of each row of ``a``, from the values at or
    beyond each row's threshold ``t`` (r,); rows where the threshold fails (or with a
    NaN) from a partition of the whole row, as np.quantile's."""
    r, N = a.shape
    upper = 2 * k >= N
    # a NaN is in no band and makes the row's maximum NaN (np.quantile then gives NaN)
    nan = np.isnan(a.max(axis=1))
    lo, hi = np.full(r, np.nan), np.full(r, np.nan)
    for i in range(r):
        if nan[i]:
            continue
        x = a[i]
        c = x[x >= t[i]] if upper else x[x <= t[i]]
        j = k - (N - c.size) if upper else k        # the rank of k within the band
        if j < 0 or j + 1 >= c.size:                # the threshold failed: the whole row
            c, j = x, k
        c = np.partition(c, [j, j + 1])
        lo[i], hi[i] = c[j], c[j + 1]
    return lo, hi


def _lerp(lo, hi, g):
    """numpy 2.4's ``_lerp`` of the quantile: lo + (hi - lo) g, from hi where g >= 1/2."""
    d = hi - lo
    res = lo + d * g
    if g >= 0.5:
        res = hi - d * (1 - g)
    return res
