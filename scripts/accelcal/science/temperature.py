"""Piecewise-linear temperature models with a continuous hinge at T0.

For a coefficient c measured at run temperatures T (measured means, never the
setpoints), with dT = T - T0::

    c(dT) = c0 + s1 * max(dT, 0) + s2 * min(dT, 0)

c0 is the value at exactly T0, s1 the slope above and s2 the slope below the
reference temperature (the paper's lambdaT1/lambdaT2, betaT1/betaT2,
gammaT1/gammaT2).  With one run on each side plus one near T0 the three
parameters are determined exactly; with more runs it is least squares and the
residual of the hinge model shows any non-linearity.
"""
from __future__ import annotations

import numpy as np


def hinge_design(dT_C):
    """Columns [1, max(dT,0), min(dT,0)] for temperature offsets ``dT_C`` (degC)."""
    dT = np.asarray(dT_C, dtype=float)
    return np.column_stack([np.ones_like(dT), np.maximum(dT, 0.0), np.minimum(dT, 0.0)])


def hinge_operator(dT_C):
    """Matrix H with (c0, s1, s2) = H @ y, for fixed run temperatures.

    Columns with no support (no run above, or none below T0) are dropped and
    their rows are NaN.  Linear in y, so Monte Carlo draws reuse it.
    """
    X = hinge_design(dT_C)
    use = [0] + [j for j in (1, 2) if np.any(X[:, j] != 0.0)]
    H = np.full((3, X.shape[0]), np.nan)
    H[use] = np.linalg.pinv(X[:, use])
    return H


def hinge_fit(dT_C, y):
    """Fit the hinge model.

    Parameters
    ----------
    dT_C : array_like, shape (n,)
        Run temperature minus T0, degC.
    y : array_like, shape (..., n)
        Coefficient per run (any unit u); leading axes are independent draws.

    Returns
    -------
    dict
        ``value_at_T0`` (u), ``slope_above`` and ``slope_below`` (u/degC, NaN
        where no run lies on that side), ``residual_rms`` (u), ``dof``,
        ``n_above``, ``n_below``.
    """
    dT = np.asarray(dT_C, dtype=float)
    y = np.asarray(y, dtype=float)
    H = hinge_operator(dT)
    beta = y @ H.T
    X = hinge_design(dT)
    fit = np.nan_to_num(beta) @ X.T
    n_par = int(np.sum(np.isfinite(H[:, 0])))
    resid = y - fit
    dof = dT.size - n_par
    return {
        "value_at_T0": beta[..., 0],
        "slope_above": beta[..., 1],
        "slope_below": beta[..., 2],
        "residual_rms": np.sqrt(np.mean(resid**2, axis=-1)),
        "residuals": resid,
        "dof": dof,
        "n_above": int(np.sum(dT > 0)),
        "n_below": int(np.sum(dT < 0)),
    }


def hinge_eval(dT_C, value_at_T0, slope_above, slope_below):
    """Evaluate the hinge model at ``dT_C``."""
    dT = np.asarray(dT_C, dtype=float)
    return value_at_T0 + np.where(dT > 0, np.nan_to_num(slope_above), 0.0) * dT \
        + np.where(dT < 0, np.nan_to_num(slope_below), 0.0) * dT
