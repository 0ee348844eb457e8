"""Conversion-function model (paper eq. 1) and its solution from an 8-point tumble.

Eq. 1, in units of the output current (mA)::

    Y = K0 + K1*ai + K2*ai**2 + K3*ai**3 + MO*aP + MP*aO + MiP*ai*aP

Accelerations are in g_n = 9.80665 m/s^2.  At dividing-head position J the
nominal attitude is theta = (J-1)*45 deg and, with gamma = g_local/g_n,

* mount ``OA`` (spindle along OA, gravity turns in the IA-PA plane):
  ai = gamma*cos(theta), aP = gamma*sin(theta), aO = 0;
* mount ``PA`` (spindle along PA, gravity turns in the IA-OA plane):
  ai = gamma*cos(theta), aO = gamma*sin(theta), aP = 0, so the MiP term
  vanishes and is not estimable.

Two solutions are provided:

``solve_lsq``
    exact linear least squares on all position means (every stroke and
    cycle, positions 1..9).
``solve_closed_form``
    the closed forms of the paper's eq. 6, re-derived from eq. 1 (see
    ``docs/derivation.md``; the printed eq. 6 has three errors).

Both take position means as an array ``Y[..., 9]`` (mA) and are vectorised
over leading axes so the Monte Carlo uncertainty evaluation can call them on
10^4 perturbed data sets at once.
"""
from __future__ import annotations

import numpy as np

G_N_M_S2 = 9.80665
SQRT2 = np.sqrt(2.0)

#: Coefficient names per mount, in design-matrix column order.
PARAMS = {
    "OA": ("K0", "K1", "K2", "K3", "M", "MiP"),
    "PA": ("K0", "K1", "K2", "K3", "M"),
}

POSITIONS = np.arange(1, 10)


def position_angles_rad(positions=POSITIONS):
    """Nominal dividing-head angle of positions 1..9, (J-1)*45 deg, in rad."""
    return (np.asarray(positions, dtype=float) - 1.0) * (np.pi / 4.0)


def inputs_g(gamma, mount, theta_rad):
    """Nominal accelerations (ai, aP, aO) in g at dividing-head angles ``theta_rad``.

    Parameters
    ----------
    gamma : float
        g_local / g_n, dimensionless.
    mount : {"OA", "PA"}
    theta_rad : array_like
        Dividing-head angle, rad.
    """
    theta = np.asarray(theta_rad, dtype=float)
    ai = gamma * np.cos(theta)
    s = gamma * np.sin(theta)
    zero = np.zeros_like(theta)
    if mount == "OA":
        return ai, s, zero
    if mount == "PA":
        return ai, zero, s
    raise ValueError(f"unknown mount {mount!r}")


def design_matrix(gamma, mount, theta_rad=None):
    """Design matrix of eq. 1 for one mount (rows: positions, columns: PARAMS[mount])."""
    if theta_rad is None:
        theta_rad = position_angles_rad()
    ai, aP, aO = inputs_g(gamma, mount, theta_rad)
    cols = [np.ones_like(ai), ai, ai**2, ai**3, aP if mount == "OA" else aO]
    if mount == "OA":
        cols.append(ai * aP)
    return np.column_stack(cols)


def evaluate(coeffs, gamma, mount, theta_rad=None):
    """Output current (mA) of eq. 1 at the nominal positions for ``coeffs`` (dict)."""
    X = design_matrix(gamma, mount, theta_rad)
    beta = np.array([coeffs.get(p, 0.0) for p in PARAMS[mount]])
    return X @ beta


def lsq_operator(gamma, mount, n_strokes=1):
    """Matrix L with beta = L @ y for y = position means of ``n_strokes`` strokes stacked.

    The least-squares solution is linear in the data; precomputing L lets the
    Monte Carlo evaluate 10^4 fits with one matrix product.
    """
    X = np.tile(design_matrix(gamma, mount), (n_strokes, 1))
    return np.linalg.pinv(X)


def solve_lsq(Y_mA, gamma, mount):
    """Least-squares fit of eq. 1 to position means.

    Parameters
    ----------
    Y_mA : ndarray, shape (..., n_strokes, 9)
        Position means of every stroke (mA), positions 1..9 in order.
    gamma : float
        g_local / g_n.
    mount : {"OA", "PA"}

    Returns
    -------
    dict
        ``coeffs`` {name: value or array} in the units of
        :data:`accelcal.science.results_json.PER_RUN_UNITS`, ``residuals_mA`` (same shape
        as Y), ``rms_residual_mA`` and ``cov`` (parameter covariance from the
        residual scatter, only for 2-D input).
    """
    Y = np.asarray(Y_mA, dtype=float)
    n_strokes = Y.shape[-2]
    L = lsq_operator(gamma, mount, n_strokes)
    y = Y.reshape(Y.shape[:-2] + (n_strokes * 9,))
    beta = y @ L.T
    X = np.tile(design_matrix(gamma, mount), (n_strokes, 1))
    resid = (y - beta @ X.T).reshape(Y.shape)
    dof = n_strokes * 9 - X.shape[1]
    rss = np.sum(resid.reshape(y.shape) ** 2, axis=-1)
    out = {
        "coeffs": {p: beta[..., i] for i, p in enumerate(PARAMS[mount])},
        "residuals_mA": resid,
        "rms_residual_mA": np.sqrt(rss / (n_strokes * 9)),
        "dof": dof,
    }
    if Y.ndim == 2 and dof > 0:
        s2 = rss / dof
        out["cov"] = s2 * np.linalg.inv(X.T @ X)
    return out


def solve_closed_form(Y_mA, gamma, mount):
    """Closed-form 8-point solution (eq. 6 re-derived from eq. 1).

    Uses the mean over strokes of each position, Y1..Y9 (mA).  With
    r = 1/sqrt(2) and g = gamma (see docs/derivation.md)::

        K0  = (Y3 + Y7) / 2
        M   = (Y3 - Y7) / (2 g)                      (MO in OA, MP in PA)
        K2  = (Y2 + Y4 + Y6 + Y8 - 4 K0) / (2 g^2)
        K1  = [2 sqrt2 (Y2 + Y8 - Y4 - Y6) - (Y1 + Y9 - 2 Y5)] / (4 g)
        K3  = [(Y1 + Y9 - 2 Y5) - sqrt2 (Y2 + Y8 - Y4 - Y6)] / (2 g^3)
        MiP = (Y2 + Y6 - Y4 - Y8) / (2 g^2)          (mount OA only)

    These are exact for data that follow eq. 1 at the nominal positions,
    whatever the cross terms.

    Parameters
    ----------
    Y_mA : ndarray, shape (..., n_strokes, 9) or (..., 9)
    gamma : float
    mount : {"OA", "PA"}

    Returns
    -------
    dict of {name: value or array}, units :data:`accelcal.science.results_json.PER_RUN_UNITS`.
    """
    Y = np.asarray(Y_mA, dtype=float)
    if Y.ndim >= 2:
        Y = Y.mean(axis=-2)
    Y1, Y2, Y3, Y4, Y5, Y6, Y7, Y8, Y9 = (Y[..., j] for j in range(9))
    g = gamma
    K0 = 0.5 * (Y3 + Y7)
    out = {
        "K0": K0,
        "K1": (2.0 * SQRT2 * (Y2 + Y8 - Y4 - Y6) - (Y1 + Y9 - 2.0 * Y5)) / (4.0 * g),
        "K2": (Y2 + Y4 + Y6 + Y8 - 4.0 * K0) / (2.0 * g**2),
        "K3": ((Y1 + Y9 - 2.0 * Y5) - SQRT2 * (Y2 + Y8 - Y4 - Y6)) / (2.0 * g**3),
        "M": (Y3 - Y7) / (2.0 * g),
    }
    if mount == "OA":
        out["MiP"] = (Y2 + Y6 - Y4 - Y8) / (2.0 * g**2)
    return out


def closed_form_operator(gamma, mount):
    """Matrix C with closed-form coefficients = C @ (Y1..Y9), for error analysis."""
    cf = solve_closed_form(np.eye(9)[:, None, :], gamma, mount)
    return np.array([cf[p] for p in PARAMS[mount]])


def solve_per_stroke(Y_mA, gamma, mount):
    """Least-squares coefficients of every stroke separately, shape (n_strokes,) each.

    Used for the scale-factor instability k1 (scatter between strokes).
    """
    Y = np.asarray(Y_mA, dtype=float)
    L = lsq_operator(gamma, mount, 1)
    beta = Y @ L.T
    return {p: beta[..., i] for i, p in enumerate(PARAMS[mount])}
