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
shared with the Monte Carlo of the solve (:mod:`accelcal.propagation`).
All functions are pure; units in every docstring (g = g_n = 9.80665 m/s^2, h, s).
"""
from __future__ import annotations

import functools
import math

import numpy as np

#: Random components whose uncertainty is an asymmetric (chi-square) interval: results.json
#: gives ``coverage_interval`` and ``coverage_probability`` with ``U`` (and ``k``) null.
ASYMMETRIC = ("k0L", "k0F", "k1", "p", "bias_instability")


# --------------------------------------------------------------------------------------
# distributions: coverage probability, quantiles, the interval of a standard deviation
# --------------------------------------------------------------------------------------

def coverage_probability(k):
    """Coverage probability of +-k standard deviations of a normal distribution."""
    return math.erf(k / math.sqrt(2.0))

def chi2_quantile(q, nu):
    """q-quantile of the chi-square distribution with ``nu`` degrees of freedom."""
    from scipy.special import chdtri

    return float(chdtri(nu, 1.0 - q))


def t_quantile(q, nu):
    """q-quantile of Student's t with ``nu`` (real, > 0) degrees of freedom."""
    from scipy.special import stdtrit

    return float(stdtrit(nu, q))


def sigma_interval(s, nu, p):
    """Two-sided interval at coverage ``p`` for a standard deviation estimated as ``s``.

    ``s`` has ``nu`` degrees of freedom (nu * s^2 / sigma^2 ~ chi2_nu).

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
    backward one b[i] = x[i] + rho b[i+1] (:func:`ar1_recursion`, the bits of
    ``scipy.signal.lfilter([1.0], [1.0, -rho], x, axis=0)``): O(n) time and
    memory for n windows, where the n x n matrix of a month-long launch
    (26,000 windows of 100 s) would need 5 GB.  ``x``: shape (n,) or (n, m).
    """
    def prod(x):
        x = np.asarray(x, float)
        if rho == 0.0:
            return x.copy()
        m = x.reshape(x.shape[0], -1)
        k = m.shape[1]
        fb = _stack_reversed(m)                     # [x, x reversed]: one sweep for both
        if _sweep_in_place(fb, rho):
            out = fb[:, :k] + fb[::-1, k:] - m
            if np.isfinite(out).all():              # no overflow: the sweep had lfilter's bits
                return out.reshape(x.shape)
            fb = _stack_reversed(m)
        fb = _ar1_recursion_exact(fb, rho)
        return (fb[:, :k] + fb[::-1, k:] - m).reshape(x.shape)

    return prod


def _stack_reversed(m):
    """[m, m reversed along axis 0], Fortran-ordered (LAPACK's layout)."""
    k = m.shape[1]
    fb = np.empty((m.shape[0], 2 * k), order="F")
    fb[:, :k] = m
    fb[:, k:] = m[::-1]
    return fb


def ar1_recursion(x, rho):
    """f[i] = x[i] + rho f[i-1] along axis 0 (f[0] = x[0]), x of shape (n,) or (n, m).

    The bits of ``scipy.signal.lfilter([1.0], [1.0, -rho], x, axis=0)``, without
    importing scipy.signal (≈ 0.45 s with the scipy.stats it imports).  lfilter runs
    the transposed direct form: y[i] = z + 1.0 x[i], then z = x[i] 0.0 - y[i] (-rho),
    z = +0 at the start (scipy/signal/_lfilter.cc, ``filt``);
    :func:`_ar1_recursion_exact` does exactly these operations in Python.

    The fast path is LAPACK's tridiagonal solve ``dgttrs`` (scipy.linalg) with
    the unit lower-bidiagonal factor L (sub-diagonal -rho, no row interchanges)
    and U = I: its forward sweep b[i+1] = b[i+1] - (-rho) b[i] is one rounded
    product and one rounded sum per element, which equal lfilter's when every
    x is finite and non-zero and no value overflows: x - (-rho) f = x + rho f
    exactly; lfilter's z = x 0.0 - f (-rho) equals rho f when rho f is not
    zero, and adding the signed zero x 0.0, or a zero z, to a non-zero x leaves
    x unchanged.  The sweep through U (b[i] = (b[i] - 0 b[i+1] - 0 b[i+2]) / 1)
    is exact for finite b (a zero of the forward sweep can only be +0, which it
    keeps).  Otherwise (a zero or non-finite x, n < 3, a non-finite result) the
    exact loop.  That needs LAPACK's ``dgtts2`` to round each product and sum (no
    fused multiply-add): so in the pinned scipy's OpenBLAS 0.3.30 (scalar SSE2
    code, checked by disassembly); ``tests/test_allan_port.py`` compares both
    paths with lfilter bit for bit, so another build that fused them would fail
    there, not change a certificate unnoticed.
    """
    x = np.asarray(x, float)
    cols = np.array(x.reshape(x.shape[0], -1), order="F")
    if not (_sweep_in_place(cols, rho) and np.isfinite(cols).all()):
        cols = _ar1_recursion_exact(x.reshape(x.shape[0], -1), rho)
    return cols.reshape(x.shape)


_DGTTRS = []


@functools.lru_cache(maxsize=8)
def _bidiagonal(n, rho):
    """dgttrs factors of L (unit diagonal, sub-diagonal -rho) and U = I, n x n."""
    return (np.full(n - 1, -rho), np.ones(n), np.zeros(n - 1), np.zeros(n - 2),
            np.arange(1, n + 1, dtype=np.int32))


def _sweep_in_place(cols, rho):
    """The recursion down the columns of the Fortran-ordered ``cols``, in place, by dgttrs.

    Only where it is proven to give lfilter's bits (n >= 3, rho finite, every value
    finite and non-zero): returns False, ``cols`` untouched, otherwise.  The caller
    checks the result for overflow.
    """
    n = cols.shape[0]
    rho = float(rho)
    if n < 3 or not math.isfinite(rho) or not cols.all() or not np.isfinite(cols).all():
        return False
    if not _DGTTRS:
        from scipy.linalg.lapack import dgttrs

        _DGTTRS.append(dgttrs)
    out, info = _DGTTRS[0](*_bidiagonal(n, rho), cols, overwrite_b=1)
    if info != 0 or out is not cols and not np.shares_memory(out, cols):
        raise RuntimeError(f"dgttrs did not sweep in place (info {info})")
    return True


def _ar1_recursion_exact(x, rho):
    """``lfilter([1.0], [1.0, -rho], x, axis=0)`` operation for operation (Python floats are
    IEEE doubles: each operation rounds as the C code's)."""
    x = np.asarray(x, float)
    cols = x.reshape(x.shape[0], -1)
    out = np.empty_like(cols)
    a1 = (-float(rho)) / 1.0                        # a[1] / a[0]
    b0, b1 = 1.0 / 1.0, 0.0 / 1.0                   # b = [1.0], zero-padded, / a[0]
    for j in range(cols.shape[1]):
        z = 0.0
        ys = []
        for xk in cols[:, j].tolist():
            y = z + b0 * xk
            ys.append(y)
            z = xk * b1 - y * a1
        out[:, j] = ys
    return out.reshape(x.shape)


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

    Returns
    -------
    float, the unit of ``s``.
    """
    return float(s) / math.sqrt(2.0 * float(nu))


def welch_satterthwaite(parts):
    """Effective degrees of freedom of sum(c_i x_i) from [(c_i * u_i, nu_i)] (JCGM 100 G.4).

    A part with infinite ``nu`` adds nothing to the denominator; returns inf when
    every part has infinite dof, and at least 1.
    """
    u2 = sum(cu * cu for cu, _ in parts)
    den = sum(cu ** 4 / nu for cu, nu in parts if math.isfinite(nu) and nu > 0)
    if den <= 0:
        return math.inf
    return max(u2 * u2 / den, 1.0)


def student_k(p, nu):
    """Two-sided Student factor t_{(1+p)/2}(nu) (the normal one for infinite nu)."""
    from scipy.special import ndtri

    if not math.isfinite(nu):
        return float(ndtri(0.5 + p / 2.0))
    return t_quantile(0.5 + p / 2.0, nu)


def cycle_scale_factors(run):
    """K1 of every cycle of a run (mA/g): the mean of its FS and BS strokes' K1.

    The least-squares solve is linear in the position means, so the solve of a
    cycle's two strokes together is the mean of their per-stroke solves.
    Strokes are stored FS, BS per cycle (:func:`accelcal.pipeline.solve_run`).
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
        Solved runs (:func:`accelcal.pipeline.solve_run`, drift-corrected).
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
