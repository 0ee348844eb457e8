"""Random components: intervals of statistics estimated from few launches or strokes.

The random components of results.json (k0L, k1, p, gammaD, k0D, k0F,
k0_random, bias_instability, hT) are statistics of few samples; their U is
the statistical uncertainty of the estimate itself (docs/uncertainty.md § 2):

* a standard deviation from ``nu`` degrees of freedom: the chi-square
  interval at coverage p (:func:`sigma_interval`, :func:`sigma_U`); k0L,
  k0F, k1 and p (``ASYMMETRIC``) report that interval with U null;
* the drift slope of a launch with correlated (AR(1)) window means:
  Student t with effective degrees of freedom (:func:`drift_slope_uncertainty`).

The coverage probability p = erf(k / sqrt 2) of a coverage factor k
(:func:`coverage_probability`) and the chi-square / Student t quantiles are
shared with the Monte Carlo of the solve (:mod:`accelcal.uncertainty.propagation`).
All functions are pure; units in every docstring (g = g_n = 9.80665 m/s^2, h, s).
"""
from __future__ import annotations

import math

import numpy as np

#: Random components whose uncertainty is an asymmetric (chi-square) interval: results.json
#: gives ``coverage_interval`` and ``coverage_probability`` with ``U`` (and ``k``) null.
ASYMMETRIC = ("k0L", "k0F", "k1", "p", "bias_instability")


# --------------------------------------------------------------------------------------
# distributions: coverage probability, quantiles, the interval of a standard deviation
# --------------------------------------------------------------------------------------

def coverage_probability(k):
    """Coverage probability of +-k standard deviations of a normal distribution.

    Parameters
    ----------
    k : float
        Coverage factor.

    Returns
    -------
    float
        erf(k / sqrt 2).
    """
    return math.erf(k / math.sqrt(2.0))

def chi2_quantile(q, nu):
    """q-quantile of the chi-square distribution.

    Parameters
    ----------
    q : float
        Probability, 0..1.
    nu : float
        Degrees of freedom (> 0).

    Returns
    -------
    float
        ``scipy.stats.chi2.ppf(q, nu)`` (dimensionless).
    """
    from scipy.stats import chi2

    return float(chi2.ppf(q, nu))


def t_quantile(q, nu):
    """q-quantile of Student's t with ``nu`` (real, > 0) degrees of freedom.

    Parameters
    ----------
    q : float
        Probability, 0..1.
    nu : float
        Degrees of freedom (real, > 0).

    Returns
    -------
    float
        ``scipy.special.stdtrit(nu, q)`` (dimensionless).
    """
    from scipy.special import stdtrit

    return float(stdtrit(nu, q))


def sigma_interval(s, nu, p):
    """Two-sided interval at coverage ``p`` for a standard deviation estimated as ``s``.

    ``s`` has ``nu`` degrees of freedom (nu * s^2 / sigma^2 ~ chi2_nu).

    Parameters
    ----------
    s : float
        Estimated standard deviation, any unit.
    nu : float
        Its degrees of freedom.
    p : float
        Coverage probability.

    Returns
    -------
    (lo, hi) : floats in the unit of s.
    """
    a = (1.0 - p) / 2.0
    return (s * math.sqrt(nu / chi2_quantile(1.0 - a, nu)),
            s * math.sqrt(nu / chi2_quantile(a, nu)))

def sigma_U(s, nu, p, factor):
    """U (upper side) and interval of ``factor * s`` from the chi-square interval of ``s``.

    Parameters
    ----------
    s : float
        Estimated standard deviation (any unit), ``nu`` degrees of freedom.
    nu : float
        Degrees of freedom of ``s``.
    p : float
        Coverage probability.
    factor : float
        Multiplier of the reported value (e.g. tP: value = tP * s).

    Returns
    -------
    (U, (lo, hi)) : float, (float, float)
        ``factor * (hi_s - s)`` and ``factor`` times the interval of s, in the
        unit of ``factor * s``.
    """
    lo, hi = sigma_interval(s, nu, p)
    return factor * (hi - s), (factor * lo, factor * hi)


# --------------------------------------------------------------------------------------
# drift slope of a launch with correlated noise
# --------------------------------------------------------------------------------------

def drift_slope_uncertainty(time_s, bias_g, window_s):
    """Standard uncertainty of the drift slope of one launch with correlated noise.

    The residuals about the least-squares line are averaged over windows of
    ``window_s`` and modelled as AR(1), correlation rho^|i-j| between window
    means.  rho is the moment estimate that accounts for the fitted line:
    the lag-1 autocorrelation the residuals of such a process would show,
    tr(M R M D) / tr(M R M) with M = I - hat matrix and D the lag-1 pairing
    (0.5 on the two off-diagonals), is matched to the observed one (the plain
    lag-1 estimate is strongly biased low for a few dozen windows); rho is
    found by 50 bisections of [0, 0.99] (0 when even rho = 0 explains the
    observed autocorrelation, 0.99 when no rho up to 0.99 does).  Then
    sigma^2 = rss / tr(M R M) and var(slope) = sigma^2 w' R w, w the
    least-squares weights of the slope.

    The traces are evaluated without forming M R M: the hat matrix is
    H = A P (A the window design, P its pseudo-inverse, rank 2), so
    M R M = R - A (P R) - (R A) P + A (P R A) P and both traces reduce to
    sums over products of n x 2 and 2 x n factors, and the product of R with
    [A, P'] is two first-order recursions (:func:`ar1_product`): O(n) time and
    memory per rho, never an n x n matrix.

    Parameters
    ----------
    time_s : array_like
        Reading times, s.
    bias_g : array_like
        Bias, g.
    window_s : float
        Averaging window, s.

    Returns
    -------
    dict or None
        ``u_g_per_h`` (g/h), ``nu_eff`` (n / f - 2, f = w'Rw / w'w the
        variance inflation of the slope, at least 1), ``rho``, ``nu_F``
        ((n - 2) / f, effective dof of the window-mean scatter about the line,
        for k0F); None with fewer than 4 windows.  With a record of only a few
        correlation times the slope's own uncertainty is poorly known: the
        coverage measured on the simulator's launches (1 h, tau = 300 s) is
        about 92 % at k = 2 (tests/test_uncertainty.py).
    """
    win = _drift_windows(time_s, bias_g, window_s)
    if win is None:
        return None
    wm, Aw, pinv = win
    n = wm.size
    e = wm - Aw @ (pinv @ wm)                       # M @ wm
    ee = float(e @ e)
    if ee <= 0:
        return {"u_g_per_h": 0.0, "nu_eff": float(n - 2), "rho": 0.0, "nu_F": float(n - 2)}
    obs = float(np.sum(e[1:] * e[:-1])) / ee
    V = np.column_stack([Aw, pinv.T])               # R @ V = [R A, (P R)']
    Pt = pinv.T

    def lag1(L, Rt):
        """0.5 * (sum of the super- and sub-diagonal) of L @ Rt.T (L, Rt: n x 2)."""
        return 0.5 * (float(np.sum(L[:-1] * Rt[1:])) + float(np.sum(L[1:] * Rt[:-1])))

    def traces(rho):
        """tr(M R M D), tr(M R M) and the product x -> R x for correlation rho."""
        R = ar1_product(rho)
        RV = R(V)
        RA, PRt = RV[:, :2], RV[:, 2:]              # R A and (P R)'
        AG = Aw @ (pinv @ RA)                       # A (P R A)
        tr = float(n) - float(np.sum(Aw * PRt)) - float(np.sum(RA * Pt)) \
            + float(np.sum(AG * Pt))
        pairs = (n - 1) * (rho if n > 1 else 0.0) - lag1(Aw, PRt) - lag1(RA, Pt) \
            + lag1(AG, Pt)
        return pairs, tr, R

    def expected(rho):
        pairs, tr, _ = traces(rho)
        return pairs / tr

    rho = _ar1_match(expected, obs)
    _, trMRM, R = traces(rho)
    return _slope_uncertainty(ee, trMRM, R, pinv, rho, n)


def ar1_product(rho):
    """x -> R x for the AR(1) correlation matrix R[i, j] = rho^|i - j|, without forming R.

    R x = f + b - x with the forward recursion f[i] = x[i] + rho f[i-1] and the
    backward one b[i] = x[i] + rho b[i+1] (:func:`ar1_recursion`): O(n) time and
    memory for n windows, where the n x n matrix of a month-long launch
    (26,000 windows of 100 s) would need 5 GB.

    Parameters
    ----------
    rho : float
        Lag-1 correlation of the window means (dimensionless, |rho| < 1).

    Returns
    -------
    callable
        ``x -> R x`` for ``x`` of shape (n,) or (n, m), in the unit of ``x``.
    """
    def prod(x):
        x = np.asarray(x, float)
        if rho == 0.0:
            return x.copy()
        m = x.reshape(x.shape[0], -1)
        k = m.shape[1]
        fb = ar1_recursion(np.hstack([m, m[::-1]]), rho)   # one pass: forward and backward
        return (fb[:, :k] + fb[::-1, k:] - m).reshape(x.shape)

    return prod


def ar1_recursion(x, rho):
    """f[i] = x[i] + rho f[i-1] along axis 0 (f[0] = x[0]).

    Parameters
    ----------
    x : array_like
        Shape (n,) or (n, m), any unit.
    rho : float
        Recursion coefficient (dimensionless).

    Returns
    -------
    ndarray
        ``scipy.signal.lfilter([1.0], [1.0, -rho], x, axis=0)``, in the unit of ``x``
        (scipy.signal is imported at the first call).
    """
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -float(rho)], np.asarray(x, float), axis=0)


def _drift_windows(time_s, bias_g, window_s):
    """Window means of a launch's residuals about its drift line, and their line fit.

    Returns
    -------
    (means, A, pinv) : ndarrays or None
        Mean residual (g) of every non-empty full window of ``window_s`` s,
        the design A = [1, mean time of the window since the first reading
        (h)] of the window means and its pseudo-inverse; None with fewer than
        4 windows.
    """
    t = np.asarray(time_s, float)
    y = np.asarray(bias_g, float)
    th = (t - t[0]) / 3600.0
    A = np.column_stack([np.ones_like(th), th])
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ c
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    nw = int((t[-1] - t[0] + dt) // window_s)
    if nw < 4:
        return None
    idx = np.floor((t - t[0]) / window_s).astype(int)
    keep = idx < nw
    cnt = np.bincount(idx[keep], minlength=nw)
    ok = cnt > 0
    wm = np.bincount(idx[keep], weights=r[keep], minlength=nw)[ok] / cnt[ok]
    wt = np.bincount(idx[keep], weights=th[keep], minlength=nw)[ok] / cnt[ok]
    if wm.size < 4:
        return None
    Aw = np.column_stack([np.ones(wm.size), wt])
    return wm, Aw, np.linalg.pinv(Aw)


def _ar1_match(expected, obs, lo=0.0, hi=0.99, iterations=50):
    """rho in [lo, hi] whose ``expected(rho)`` matches ``obs``, by bisection.

    ``lo`` when even expected(lo) >= obs, ``hi`` when expected(hi) <= obs;
    otherwise the midpoint of the bracket after ``iterations`` halvings
    (expected(lo) < obs <= expected(hi) kept throughout).
    """
    if expected(lo) >= obs:
        return lo
    if expected(hi) <= obs:
        return hi
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if expected(mid) < obs:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _slope_uncertainty(ee, trMRM, R, pinv, rho, n=None):
    """The result of :func:`drift_slope_uncertainty` from rss, tr(M R M), R (the matrix,
    or the product x -> R x of n windows) and pinv(A)."""
    n = R.shape[0] if n is None else n
    sigma2 = ee / trMRM
    w = pinv[1]
    wRw = float(w @ (R(w) if callable(R) else R @ w))
    f = wRw / float(w @ w)
    return {"u_g_per_h": math.sqrt(sigma2 * wRw), "nu_eff": max(n / f - 2.0, 1.0), "rho": rho,
            "nu_F": max((n - 2.0) / f, 1.0)}


# --------------------------------------------------------------------------------------
# standard uncertainties of the random components (issue 23: U = k * u exactly)
# --------------------------------------------------------------------------------------

def sigma_standard_u(s, nu):
    """First-order standard uncertainty of a standard deviation ``s`` with ``nu`` dof.

    var(s) ~ s^2 / (2 nu) for a normal population (the delta method on
    nu s^2 / sigma^2 ~ chi2_nu); used where a chi-square-interval component is
    combined with others (k0_random, eq. 3), never as its own U.

    Parameters
    ----------
    s : float
        Standard deviation, any unit.
    nu : float
        Its degrees of freedom.

    Returns
    -------
    float, the unit of ``s``.
    """
    return float(s) / math.sqrt(2.0 * float(nu))


def welch_satterthwaite(parts):
    """Effective degrees of freedom of sum(c_i x_i) from [(c_i * u_i, nu_i)] (JCGM 100 G.4).

    A part with infinite ``nu`` adds nothing to the denominator; returns inf when
    every part has infinite dof, and at least 1.

    Parameters
    ----------
    parts : list of (float, float)
        (sensitivity times standard uncertainty, in the result's unit; dof).

    Returns
    -------
    float, degrees of freedom.
    """
    u2 = sum(cu * cu for cu, _ in parts)
    den = sum(cu ** 4 / nu for cu, nu in parts if math.isfinite(nu) and nu > 0)
    if den <= 0:
        return math.inf
    return max(u2 * u2 / den, 1.0)


def student_k(p, nu):
    """Two-sided Student factor t_{(1+p)/2}(nu) (the normal one for infinite nu).

    Parameters
    ----------
    p : float
        Coverage probability.
    nu : float
        Degrees of freedom (inf: normal).

    Returns
    -------
    float, the coverage factor.
    """
    from scipy.special import ndtri

    if not math.isfinite(nu):
        return float(ndtri(0.5 + p / 2.0))
    return t_quantile(0.5 + p / 2.0, nu)
