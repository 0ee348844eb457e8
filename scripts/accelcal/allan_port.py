"""Overlapping Allan deviation, noise identification and Greenhall EDF ported from AllanTools.

Licence of this module
----------------------
This module is a derivative work of AllanTools 2024.06
(https://github.com/aewallin/allantools, Anders Wallin and contributors),
Copyright (C) the AllanTools authors, and is distributed under the terms of the
GNU Lesser General Public License, version 3 or (at your option) any later
version (LGPL-3.0-or-later), as AllanTools is.  It stays under that licence
within the otherwise unlicensed, internal ``accelcal`` package; the rest of the
package only calls it.  This program is distributed in the hope that it will be
useful, but WITHOUT ANY WARRANTY; without even the implied warranty of
MERCHANTABILITY or FITNESS FOR A PARTICULAR PURPOSE.  See the GNU Lesser
General Public License for more details: <https://www.gnu.org/licenses/>; its
text (as AllanTools 2024.06 ships it) is ``allan_port.LGPL-3.0.txt`` next to this file.

Ported, step by step (same numpy calls, same arithmetic in the same order, so
the same bits; ``tests/test_allan_port.py`` compares every function with the
library bit for bit), from AllanTools 2024.06:

* ``allantools/allantools.py``: ``oadev`` (frequency data), ``calc_adev_phase``,
  ``input_to_phase``, ``frequency2phase``, ``trim_data``, ``tau_generator``,
  ``remove_small_ns``;
* ``allantools/ci.py``: ``confidence_interval``, ``lag1_acf`` (vectorised,
  same bits), ``autocorr_noise_id`` (frequency data), ``detrend``,
  ``edf_greenhall`` and ``greenhall_BasicSum``, ``greenhall_sz``,
  ``greenhall_sx``, ``greenhall_sw``, ``greenhall_table1/2/3``, ``edf_simple``.

Why a port: importing ``allantools`` imports ``scipy.stats``,
``scipy.interpolate``, ``scipy.integrate`` and ``scipy.signal`` at module level,
≈ 0.45 s of every batch job's start-up, for functions that need only numpy.
The chi-squared quantile that ``confidence_interval`` takes from
``scipy.stats.chi2.ppf`` is :func:`chi2_ppf`, the same ``scipy.special`` call
that scipy makes (``chi2_gen._ppf`` behind ``rv_continuous.ppf``).  AllanTools
stays a pinned dependency: the tests use it as the reference.

Units: whatever the caller's data are in (the package passes bias in g as
frequency data); times in s, rates in Hz.
"""
from __future__ import annotations

import numpy as np

#: 1-sigma confidence level, as ``allantools.ci.ONE_SIGMA_CI``.
ONE_SIGMA_CI = 0.68268949213708585


# --------------------------------------------------------------------------------------
# chi-squared quantile: scipy.stats.chi2.ppf(q, df) for scalars, without scipy.stats
# --------------------------------------------------------------------------------------

def chi2_ppf(q, df):
    """``scipy.stats.chi2.ppf(q, df)`` for scalar ``q`` and ``df``, the same bits.

    scipy 1.17 evaluates it in ``rv_continuous.ppf`` as ``chi2_gen._ppf(q, df) *
    scale + loc`` with scale 1 and loc 0, ``_ppf`` being ``2 *
    scipy.special.gammaincinv(df / 2, q)``; argument handling as there: NaN for
    df <= 0 (or NaN) or q outside [0, 1], the support's ends 0 and inf at q = 0
    and q = 1.

    Returns
    -------
    numpy.float64
    """
    from scipy.special import gammaincinv

    q, df = np.asarray(q), np.asarray(df)
    if not df > 0:
        return np.float64(np.nan)
    if q == 0:
        return np.float64(0.0)
    if q == 1:
        return np.float64(np.inf)
    if not (0 < q and q < 1):
        return np.float64(np.nan)
    return np.float64(2 * gammaincinv(df / 2, q) * 1 + 0)


def confidence_interval(dev, edf, ci=ONE_SIGMA_CI, ppf=chi2_ppf):
    """``allantools.confidence_interval(dev, edf, ci)``: (dev_min, dev_max).

    ``ppf(q, edf)`` is the chi-squared quantile (default :func:`chi2_ppf`; the
    caller may pass a memoised one).  NIST SP1065 eq. (45).
    """
    ci_l = min(np.abs(ci), np.abs((ci - 1))) / 2
    ci_h = 1 - ci_l
    chi2_l = ppf(ci_l, edf)
    chi2_h = ppf(ci_h, edf)
    variance = dev * dev
    var_l = float(edf) * variance / chi2_h
    var_h = float(edf) * variance / chi2_l
    return (np.sqrt(var_l), np.sqrt(var_h))


# --------------------------------------------------------------------------------------
# overlapping Allan deviation of frequency data (allantools.oadev, data_type="freq")
# --------------------------------------------------------------------------------------

def trim_data(x):
    """Leading and trailing NaNs removed (``allantools.trim_data``)."""
    first = 0
    while np.isnan(x[first]):
        first += 1
    last = len(x)
    while np.isnan(x[last - 1]):
        last -= 1
    return x[first:last]


def frequency2phase(freqdata, rate):
    """Phase (time integral) of frequency data (``allantools.frequency2phase``).

    The mean is removed first; the phase starts at 0 and has one point more
    than the frequency data.
    """
    dt = 1.0 / float(rate)
    freqdata = trim_data(freqdata)
    freqdata = freqdata - np.nanmean(freqdata)
    phasedata = np.cumsum(freqdata) * dt
    phasedata = np.insert(phasedata, 0, 0)
    return phasedata


def input_to_phase(data, rate, data_type):
    """Phase data from phase or frequency data (``allantools.input_to_phase``)."""
    if data_type == "phase":
        return data
    elif data_type == "freq":
        return frequency2phase(data, rate)
    else:
        raise Exception("unknown data_type: " + data_type)


def tau_generator(data, rate, taus=None):
    """Averaging factors for the requested taus (``allantools.tau_generator``).

    ``taus``: array or non-empty list of s, or one of "all", "octave"
    (default), "decade", "log10".

    Returns
    -------
    (data, m, taus) : the data as an array, the averaging factors m (floats,
    sorted, unique, 0 < m < len(data)) and the taus m / rate actually used.
    """
    if rate == 0:
        raise RuntimeError("Warning! rate==0")
    if taus is None:
        taus = "octave"
    elif isinstance(taus, list) and taus == []:
        taus = "octave"
    if isinstance(taus, np.ndarray) or isinstance(taus, list) and len(taus):
        pass
    elif taus == "all":
        taus = (1.0 / rate) * np.linspace(1.0, len(data), len(data))
    elif taus == "octave":
        maxn = np.floor(np.log2(len(data)))
        taus = (1.0 / rate) * np.logspace(0, int(maxn), int(maxn + 1), base=2.0)
    elif taus == "log10":
        maxn = np.log10(len(data))
        taus = (1.0 / rate) * np.logspace(0, maxn, int(10 * maxn), base=10.0)
    elif taus == "decade":
        maxn = np.floor(np.log10(len(data)))
        taus = []
        for k in range(int(maxn + 1)):
            taus.append(1.0 * (1.0 / rate) * pow(10.0, k))
            taus.append(2.0 * (1.0 / rate) * pow(10.0, k))
            taus.append(4.0 * (1.0 / rate) * pow(10.0, k))
    data, taus = np.array(data), np.array(taus)
    rate = float(rate)
    maximum_m = len(data)
    m = np.round(taus * rate)
    taus_valid = (m < len(data)) & (m > 0) & (m <= maximum_m)
    m = m[taus_valid]
    m = m[m != 0]
    m = np.unique(m)
    if len(m) == 0:
        print("Warning: sanity-check on tau failed!")
        print("   len(data)=", len(data), " rate=", rate, "taus= ", taus)
    taus2 = m / float(rate)
    return data, m, taus2


def calc_adev_phase(phase, rate, mj, stride):
    """(dev, deverr, n) of the (overlapping, stride 1) ADEV at m = ``mj``, NIST SP1065
    eqs. (7), (11) (``allantools.calc_adev_phase``)."""
    mj = int(mj)
    stride = int(stride)
    d2 = phase[2 * mj::stride]
    d1 = phase[1 * mj::stride]
    d0 = phase[::stride]
    n = min(len(d0), len(d1), len(d2))
    if n == 0:
        RuntimeWarning("Data array length is too small: %i" % len(phase))
        n = 1
    v_arr = d2[:n] - 2 * d1[:n] + d0[:n]
    s = np.sum(v_arr * v_arr)
    dev = np.sqrt(s / (2.0 * n)) / mj * rate
    deverr = dev / np.sqrt(n)
    return dev, deverr, n


def remove_small_ns(taus, devs, deverrs, ns):
    """Results with n <= 1 removed (``allantools.remove_small_ns``); UserWarning if none
    remains."""
    ns_big_enough = ns > 1
    o_taus = taus[ns_big_enough]
    o_devs = devs[ns_big_enough]
    o_ns = ns[ns_big_enough]
    o_deverrs = deverrs[ns_big_enough]
    if len(o_devs) == 0:
        print("remove_small_ns() nothing remains!?")
        raise UserWarning
    return o_taus, o_devs, o_deverrs, o_ns


def oadev(data, rate=1.0, data_type="phase", taus=None):
    """Overlapping Allan deviation (``allantools.oadev``).

    Parameters
    ----------
    data : ndarray
        Phase (s) or frequency data.
    rate : float
        Sample rate, Hz.
    data_type : {"phase", "freq"}
    taus : array or keyword, optional
        Averaging times, s (see :func:`tau_generator`).

    Returns
    -------
    (taus, ad, ade, ns) : ndarrays
        Taus used (s), deviation, its simple error dev/sqrt(n), number of terms.
    """
    phase = input_to_phase(data, rate, data_type)
    (phase, m, taus_used) = tau_generator(phase, rate, taus)
    ad = np.zeros_like(taus_used)
    ade = np.zeros_like(taus_used)
    adn = np.zeros_like(taus_used)
    for idx, mj in enumerate(m):
        (ad[idx], ade[idx], adn[idx]) = calc_adev_phase(phase, rate, mj, 1)
    return remove_small_ns(taus_used, ad, ade, adn)


# --------------------------------------------------------------------------------------
# noise identification (lag-1 autocorrelation, Riley 2004)
# --------------------------------------------------------------------------------------

def detrend(x, deg=1):
    """``x`` minus its least-squares polynomial of degree ``deg`` in the index
    (``allantools.ci.detrend``)."""
    t = range(len(x))
    p = np.polyfit(t, x, deg)
    residual = x - np.polyval(p, t)
    return residual


def lag1_acf(x):
    """Lag-1 autocorrelation as ``allantools.ci.lag1_acf`` (Riley 2004, eq. 2), vectorised.

    The same arithmetic in the same order, so the same bits: the library's
    loops sum left to right (here ``np.cumsum``, which is sequential) and
    square with ``pow`` (here ``np.float_power``, the C ``pow`` per element).
    """
    x = np.asarray(x, dtype=float)
    mu = np.mean(x)
    d = x - mu
    a = np.cumsum(d[:-1] * d[1:])[-1] if d.size > 1 else 0
    b = np.cumsum(np.float_power(d, 2))[-1]
    return a / b


def autocorr_noise_id_freq(x, af, dmin=0, dmax=2):
    """``allantools.autocorr_noise_id(x, af, data_type="freq", dmin, dmax)[0]``.

    The library's algorithm step by step (average by ``af``, remove the
    linear drift, difference until the lag-1 rho < 0.25), with its pure-Python
    lag-1 autocorrelation replaced by the identical vectorised :func:`lag1_acf`.

    Returns
    -------
    int
        Power-law exponent alpha of the frequency noise.

    Raises
    ------
    NotImplementedError
        Fewer than 30 averages (as the library, without its message on stdout).
    """
    y_cut = np.array(x[:len(x) - (len(x) % af)])
    x = np.average(y_cut.reshape((len(y_cut) // af, af)), axis=1)
    x = detrend(x, deg=1)
    if len(x) < 30:
        raise NotImplementedError
    d = 0
    while True:
        r1 = lag1_acf(x)
        rho = r1 / (1.0 + r1)
        if d >= dmin and (rho < 0.25 or d >= dmax):
            return int(-1.0 * np.round(2 * rho) - 2.0 * d)
        x = np.diff(x)
        d = d + 1


# --------------------------------------------------------------------------------------
# equivalent degrees of freedom (Greenhall 2004; NIST SP1065 Table 5)
# --------------------------------------------------------------------------------------

def edf_greenhall(alpha, d, m, N, overlapping=False, modified=False):
    """Equivalent degrees of freedom (``allantools.ci.edf_greenhall``, Greenhall 2004).

    Parameters
    ----------
    alpha : int
        Noise type, +2 ... -4 (alpha + 2 d > 1).
    d : int
        1 first-difference, 2 Allan, 3 Hadamard variance.
    m : int
        Averaging factor, tau = m * tau0.
    N : int
        Number of phase observations.
    overlapping, modified : bool
        True, False for the overlapping ADEV.

    Raises
    ------
    AssertionError, NotImplementedError
        Where the library raises them (alpha + 2 d <= 1; alpha = 2 with
        ceil(r) <= d; no matching case).
    """
    if modified:
        F = 1
    else:
        F = int(m)
    if overlapping:
        S = int(m)
    else:
        S = 1
    assert (alpha + 2 * d > 1.0)
    L = m / F + m * d
    M = 1 + np.floor(S * (N - L) / m)
    J = min(M, (d + 1) * S)
    J_max = 100
    r = M / S
    if int(F) == 1 and modified:
        if J <= J_max:
            inv_edf = (1.0 / (pow(greenhall_sz(0, 1, alpha, d), 2) * M)) * \
                greenhall_BasicSum(J, M, S, 1, alpha, d)
            return 1.0 / inv_edf
        elif r > d + 1:
            (a0, a1) = greenhall_table1(alpha, d)
            inv_edf = (1.0 / r) * (a0 - a1 / r)
            return 1.0 / inv_edf
        else:
            m_prime = J_max / r
            inv_edf = ((1.0 / (pow(greenhall_sz(0, F, alpha, d), 2) * J_max)) *
                       greenhall_BasicSum(J_max, J_max, m_prime, 1, alpha, d))
            return 1.0 / inv_edf
    elif int(F) == int(m) and int(alpha) <= 0 and not modified:
        if J <= J_max:
            if m * (d + 1) <= J_max:
                m_prime = m
            else:
                m_prime = float('inf')
            inv_edf = ((1.0 / (pow(greenhall_sz(0, m_prime, alpha, d), 2) * M)) *
                       greenhall_BasicSum(J, M, S, m_prime, alpha, d))
            return 1.0 / inv_edf
        elif r > d + 1:
            (a0, a1) = greenhall_table2(alpha, d)
            inv_edf = (1.0 / r) * (a0 - a1 / r)
            return 1.0 / inv_edf
        else:
            m_prime = J_max / r
            inv_edf = (
                (1.0 / (pow(greenhall_sz(0, float('inf'), alpha, d), 2) * J_max)) *
                greenhall_BasicSum(J_max, J_max, m_prime, float('inf'), alpha, d))
            return 1.0 / inv_edf
    elif int(F) == int(m) and int(alpha) == 1 and not modified:
        if J <= J_max:
            inv_edf = ((1.0 / (pow(greenhall_sz(0, m, 1, d), 2) * M)) *
                       greenhall_BasicSum(J, M, S, m, 1, d))
            return 1.0 / inv_edf
        elif r > d + 1:
            (a0, a1) = greenhall_table2(alpha, d)
            (b0, b1) = greenhall_table3(alpha, d)
            inv_edf = (1.0 / (pow(b0 + b1 * np.log(m), 2) * r)) * (a0 - a1 / r)
            return 1.0 / inv_edf
        else:
            m_prime = J_max / r
            (b0, b1) = greenhall_table3(alpha, d)
            inv_edf = (
                (1.0 / (pow(b0 + b1 * np.log(m), 2) * J_max)) *
                greenhall_BasicSum(J_max, J_max, m_prime, m_prime, 1, d))
            return 1.0 / inv_edf
    elif int(F) == int(m) and int(alpha) == 2 and not modified:
        K = np.ceil(r)
        if K <= d:
            raise NotImplementedError
        else:
            from scipy.special import binom

            a0 = (binom(4 * d, 2 * d) / pow(binom(2 * d, d), 2))
            a1 = d / 2.0
            inv_edf = (1.0 / M) * (a0 - a1 / r)
            return 1.0 / inv_edf
    print("greenhall_edf() no matching case!")
    raise NotImplementedError


def greenhall_BasicSum(J, M, S, F, alpha, d):
    """Greenhall 2004, eq. (10)."""
    first = pow(greenhall_sz(0, F, alpha, d), 2)
    second = ((1 - float(J) / float(M)) *
              pow(greenhall_sz(float(J) / float(S), F, alpha, d), 2))
    third = 0
    for j in range(1, int(J)):
        third += (2 * (1.0 - float(j) / float(M)) *
                  pow(greenhall_sz(float(j) / float(S), F, alpha, d), 2))
    return first + second + third


def greenhall_sz(t, F, alpha, d):
    """Greenhall 2004, eq. (9)."""
    if d == 1:
        a = 2 * greenhall_sx(t, F, alpha)
        b = greenhall_sx(t - 1.0, F, alpha)
        c = greenhall_sx(t + 1.0, F, alpha)
        return a - b - c
    elif d == 2:
        a = 6 * greenhall_sx(t, F, alpha)
        b = 4 * greenhall_sx(t - 1.0, F, alpha)
        c = 4 * greenhall_sx(t + 1.0, F, alpha)
        dd = greenhall_sx(t - 2.0, F, alpha)
        e = greenhall_sx(t + 2.0, F, alpha)
        return a - b - c + dd + e
    elif d == 3:
        a = 20.0 * greenhall_sx(t, F, alpha)
        b = 15.0 * greenhall_sx(t - 1.0, F, alpha)
        c = 15.0 * greenhall_sx(t + 1.0, F, alpha)
        dd = 6.0 * greenhall_sx(t - 2.0, F, alpha)
        e = 6.0 * greenhall_sx(t + 2.0, F, alpha)
        f = greenhall_sx(t - 3.0, F, alpha)
        g = greenhall_sx(t + 3.0, F, alpha)
        return a - b - c + dd + e - f - g
    assert (0)


def greenhall_sx(t, F, alpha):
    """Greenhall 2004, eq. (8)."""
    if F == float('inf'):
        return greenhall_sw(t, alpha + 2)
    a = 2 * greenhall_sw(t, alpha)
    b = greenhall_sw(t - 1.0 / float(F), alpha)
    c = greenhall_sw(t + 1.0 / float(F), alpha)
    return pow(F, 2) * (a - b - c)


def greenhall_sw(t, alpha):
    """Greenhall 2004, eq. (7)."""
    alpha = int(alpha)
    if alpha == 2:
        return -np.abs(t)
    elif alpha == 1:
        if t == 0:
            return 0
        else:
            return pow(t, 2) * np.log(np.abs(t))
    elif alpha == 0:
        return np.abs(pow(t, 3))
    elif alpha == -1:
        if t == 0:
            return 0
        else:
            return pow(t, 4) * np.log(np.abs(t))
    elif alpha == -2:
        return np.abs(pow(t, 5))
    elif alpha == -3:
        if t == 0:
            return 0
        else:
            return pow(t, 6) * np.log(np.abs(t))
    elif alpha == -4:
        return np.abs(pow(t, 7))
    assert (0)


def greenhall_table3(alpha, d):
    """Greenhall 2004, Table 3."""
    assert (alpha == 1)
    idx = d - 1
    table3 = [(6.0, 4.0), (15.23, 12.0), (47.8, 40.0)]
    return table3[idx]


def greenhall_table2(alpha, d):
    """Greenhall 2004, Table 2."""
    row_idx = int(-alpha + 2)
    assert (row_idx in [0, 1, 2, 3, 4, 5])
    col_idx = int(d - 1)
    table2 = [
        [(3.0 / 2.0, 1.0 / 2.0), (35.0 / 18.0, 1.0), (231.0 / 100.0, 3.0 / 2.0)],
        [(78.6, 25.2), (790.0, 410.0), (9950.0, 6520.0)],
        [(2.0 / 3.0, 1.0 / 6.0), (2.0 / 3.0, 1.0 / 3.0), (7.0 / 9.0, 1.0 / 2.0)],
        [(-1, -1), (0.852, 0.375), (0.997, 0.617)],
        [(-1, -1), (1.079, 0.368), (1.033, 0.607)],
        [(-1, -1), (-1, -1), (1.053, 0.553)],
        [(-1, -1), (-1, -1), (1.302, 0.535)]]
    return table2[row_idx][col_idx]


def greenhall_table1(alpha, d):
    """Greenhall 2004, Table 1."""
    row_idx = int(-alpha + 2)
    col_idx = int(d - 1)
    table1 = [
        [(2.0 / 3.0, 1.0 / 3.0), (7.0 / 9.0, 1.0 / 2.0), (22.0 / 25.0, 2.0 / 3.0)],
        [(0.840, 0.345), (0.997, 0.616), (1.141, 0.843)],
        [(1.079, 0.368), (1.033, 0.607), (1.184, 0.848)],
        [(-1, -1), (1.048, 0.534), (1.180, 0.816)],
        [(-1, -1), (1.302, 0.535), (1.175, 0.777)],
        [(-1, -1), (-1, -1), (1.194, 0.703)],
        [(-1, -1), (-1, -1), (1.489, 0.702)]]
    return table1[row_idx][col_idx]


def edf_simple(N, m, alpha):
    """Equivalent degrees of freedom, simple formulae (NIST SP1065 Table 5, Stein 1985;
    ``allantools.ci.edf_simple``).

    ``N`` phase samples, averaging factor ``m``; alpha in {2, 1, 0, -1, -2},
    else N - 1 (with the library's message on stdout).
    """
    N = float(N)
    m = float(m)
    if alpha in [2, 1, 0, -1, -2]:
        if alpha == +2:
            edf = (N + 1) * (N - 2 * m) / (2 * (N - m))
        if alpha == 0:
            edf = (((3 * (N - 1) / (2 * m)) - (2 * (N - 2) / N)) *
                   ((4 * pow(m, 2)) / ((4 * pow(m, 2)) + 5)))
        if alpha == 1:
            a = (N - 1) / (2 * m)
            b = (2 * m + 1) * (N - 1) / 4
            edf = np.exp(np.sqrt(np.log(a) * np.log(b)))
        if alpha == -1:
            if m == 1:
                edf = 2 * (N - 2) / (2.3 * N - 4.9)
            if m >= 2:
                edf = 5 * N**2 / (4 * m * (N + (3 * m)))
        if alpha == -2:
            a = (N - 2) / (m * (N - 3)**2)
            b = (N - 1)**2
            c = 3 * m * (N - 1)
            d = 4 * m**2
            edf = a * (b - c + d)
    else:
        edf = (N - 1)
        print("Noise type not recognized."
              " Defaulting to N - 1 degrees of freedom.")
    return edf
