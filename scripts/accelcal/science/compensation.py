"""The compensation model of the navigation system: its definition, inversion and uncertainty.

results.json ``compensation`` (shared/spec/results-format.md, "Additions for the
navigation system and digital certificates"; docs/compensation.md) states the
conversion function of one accelerometer over its tested temperature range in
the symbols of the coefficient keys (the paper's eq. 4 and 5)::

    I = K1*(1 + 1e-6*betaT*dT) * (k0 + lambdaT*dT + a_i + k2*a_i^2 + k3*a_i^3
        + (deltaO + gammaOT*dT)*a_p + (deltaP + gammaPT*dT)*a_o + deltaIP*a_i*a_p)

with dT = T - T0 and each slope the one of its side of T0 (``...T1`` for
dT > 0, ``...T2`` for dT < 0).  At T0 it is eq. 5, I = K0 + K1 a_i + K2 a_i^2
+ K3 a_i^3 + MO a_p + MP a_o + MiP a_i a_p (K0 = k0 K1, ...).

The block's model terms and hysteresis in use (:func:`model_terms`,
:func:`hysteresis_in_use`, used by :func:`accelcal.science.results_json.compensation`);
:func:`compensate` inverts the model (Newton on arrays) for a_i and propagates
the standard uncertainty of a_i from the parameters' covariance (analytic
Jacobian), the model term, the hysteresis in use (the navigation system does
not know the branch) and the resolution of the current.  The command line and
the public entry point are :mod:`accelcal.compensate`.  Units: mA, degC,
g = g_n = 9.80665 m/s^2.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

#: The compensation parameters, in the order of ``compensation.parameters`` (coefficient
#: keys: the values at T0, then the slopes of each side of T0).
PARAMETERS = ("k0", "K1", "k2", "k3", "deltaO", "deltaP", "deltaIP",
              "lambdaT1", "lambdaT2", "betaT1", "betaT2",
              "gammaOT1", "gammaOT2", "gammaPT1", "gammaPT2")

#: Parameters the model holds constant over temperature (eq. 4 gives them no slope):
#: their variation over the tested range is the model term (docs/compensation.md).
CONSTANT_IN_T = ("k2", "k3", "deltaIP")

MODEL_TEXT = (
    "I_mA = K1*(1 + 1e-6*betaT*dT)*(k0 + lambdaT*dT + a_i + k2*a_i^2 + k3*a_i^3"
    " + (deltaO + gammaOT*dT)*a_p + (deltaP + gammaPT*dT)*a_o + deltaIP*a_i*a_p);"
    " dT = T_C - reference_temperature_C; lambdaT, betaT, gammaOT, gammaPT are"
    " lambdaT1, betaT1, gammaOT1, gammaPT1 where dT > 0 and lambdaT2, betaT2,"
    " gammaOT2, gammaPT2 where dT < 0; a_i, a_p, a_o in g_n = 9.80665 m/s^2 along"
    " IA, PA, OA; a parameter absent from parameters is 0 (its mount not tested);"
    " at dT = 0 this is I = K0 + K1*a_i + K2*a_i^2 + K3*a_i^3 + MO*a_p + MP*a_o"
    " + MiP*a_i*a_p")

#: |acceleration| (g) beyond which a point is outside what the model was tested for.
A_LIMIT_G = 1.2

#: The first software version whose results.json carries ``compensation``.
WRITTEN_SINCE = "0.2.0"

#: Flag codes of points outside the tested domain (``--extrapolate``).
FLAG_TEMPERATURE = "temperature_outside_tested_range"
FLAG_ACCELERATION = "acceleration_beyond_1.2_g"


class CompensationError(ValueError):
    """A point outside the tested domain, or results without a compensation block.

    ``index`` is the 0-based point (None when no point is concerned).
    """

    def __init__(self, message, index=None):
        super().__init__(message)
        self.index = index


# ------------------------------------------------------------------ results.json side
def model_terms(coefficients, temperature_models, T0_C, range_C):
    """Model term (standard uncertainty, parameter units) of each parameter.

    The parameters of :data:`CONSTANT_IN_T` are held at their T0 value over
    the range: the largest change of their hinge fit (results.json
    ``temperature_models``) over the tested range is the half-width of a
    rectangular term.  The temperature model's own lack of fit is a source of
    the Monte Carlo draws (docs/uncertainty.md), hence already in the
    covariance: 0 for the other parameters.

    Parameters
    ----------
    coefficients : dict
        results.json ``coefficients``.
    temperature_models : dict
        results.json ``temperature_models``.
    T0_C : float
        Reference temperature, degC.
    range_C : (float, float)
        Tested temperature range, degC.

    Returns
    -------
    dict {parameter: float}
    """
    out = {}
    for key in PARAMETERS:
        tm = temperature_models.get(key) if key in CONSTANT_IN_T else None
        if tm is None:
            out[key] = 0.0
            continue
        above = abs(tm.get("slope_above") or 0.0) * max(range_C[1] - T0_C, 0.0)
        below = abs(tm.get("slope_below") or 0.0) * max(T0_C - range_C[0], 0.0)
        out[key] = max(above, below) / math.sqrt(3.0)
    return out


def hysteresis_in_use(coefficients):
    """Standard uncertainty (g) of the bias from the hysteresis in use.

    The navigation system does not know on which branch of the temperature
    hysteresis loop (full width hT) the bias is: after a temperature change of
    more than the loop's width it sits on one of them, +-hT/2 from the loop's
    centre, which the calibration estimates.  Two-point (the largest variance of
    any distribution within +-hT/2, as the budget's hysteresis source of the
    runs), with the half-width's own uncertainty u(hT)/2:
    u^2 = (hT^2 + u(hT)^2) / 4.

    Parameters
    ----------
    coefficients : dict
        results.json ``coefficients`` (``hT``: value and ``u``, or U and k), g.

    Returns
    -------
    float or None
        u in g; None when hT was not measured.
    """
    e = coefficients.get("hT") or {}
    hT = e.get("value")
    if hT is None:
        return None
    u = e.get("u")
    if u is None and e.get("U") is not None and e.get("k"):
        u = e["U"] / e["k"]
    return math.sqrt((hT * hT + (u or 0.0) ** 2) / 4.0)


# ------------------------------------------------------------------ navigation side
def load(results):
    """The compensation block of ``results``, checked.

    Parameters
    ----------
    results : dict or path
        results.json as a dict, or its path.

    Returns
    -------
    dict
        results.json ``compensation``.

    Raises
    ------
    CompensationError
        When the block is missing (results.json of an older version).
    """
    if not isinstance(results, dict):
        results = json.loads(Path(results).read_text())
    comp = results.get("compensation")
    if not comp:
        version = (results.get("provenance") or {}).get("software_version", "unknown")
        raise CompensationError(
            f"results.json of {results.get('serial', '?')} (software version {version}) "
            f"has no 'compensation' block: it is written by accelcal {WRITTEN_SINCE} and "
            f"later; re-issue the certificate with that version")
    return comp


def _hysteresis_u(comp, override):
    """u (g) of the hysteresis in use: the caller's statement, else the block's."""
    u = comp.get("hysteresis_in_use", {}).get("u_g") if override is None else override
    if u is None:
        raise CompensationError(
            "compensation.hysteresis_in_use.u_g is null (hT was not measured): state the "
            "bias hysteresis in use with hysteresis_u_g= (--hysteresis-u-g)")
    return float(u)


def _theta(comp):
    """Full parameter vector (PARAMETERS order, 0 where absent), covariance, model term."""
    idx = [PARAMETERS.index(p) for p in comp["parameters"]]
    th = np.zeros(len(PARAMETERS))
    th[idx] = comp["values"]
    C = np.zeros((len(PARAMETERS),) * 2)
    C[np.ix_(idx, idx)] = np.asarray(comp["covariance"], dtype=float)
    mt = np.zeros(len(PARAMETERS))
    mt[idx] = comp["model_term"]
    return th, C, mt


def _side(x, dT):
    """The slope pair ``x`` = (above, below) chosen per point by the sign of dT."""
    return np.where(dT > 0, x[0], x[1])


def current(results, a_i_g, temperature_C, a_p_g=0.0, a_o_g=0.0):
    """The model's output current at the given accelerations and temperature.

    The forward model of ``compensation`` (:data:`MODEL_TEXT`), the inverse of
    :func:`compensate`.

    Parameters
    ----------
    results : dict or path
        results.json (with ``compensation``).
    a_i_g, temperature_C, a_p_g, a_o_g : array_like
        Accelerations along IA, PA, OA (g) and temperature (degC).

    Returns
    -------
    ndarray
        Output current, mA.
    """
    comp = load(results)
    th = _theta(comp)[0]
    a, T, a_p, a_o = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                           (a_i_g, temperature_C, a_p_g, a_o_g)))
    dT = T - comp["reference_temperature_C"]
    s1, c0, lin = _terms(th, dT, a_p, a_o)
    P = dict(zip(PARAMETERS, th))
    return s1 * (c0 + a * (lin + a * (P["k2"] + P["k3"] * a)))


def _terms(th, dT, a_p, a_o):
    """K1(T) (mA/g), the terms without a_i (g) and the factor of a_i of the model."""
    P = dict(zip(PARAMETERS, th))
    s1 = P["K1"] * (1.0 + 1e-6 * _side((P["betaT1"], P["betaT2"]), dT) * dT)
    c0 = (P["k0"] + _side((P["lambdaT1"], P["lambdaT2"]), dT) * dT
          + (P["deltaO"] + _side((P["gammaOT1"], P["gammaOT2"]), dT) * dT) * a_p
          + (P["deltaP"] + _side((P["gammaPT1"], P["gammaPT2"]), dT) * dT) * a_o)
    return s1, c0, 1.0 + P["deltaIP"] * a_p


def invert(th, current_mA, dT, a_p, a_o):
    """a_i solving the model for the current, by Newton's method on arrays.

    Parameters
    ----------
    th : ndarray (p,)
        Parameter values in :data:`PARAMETERS` order (0 where absent).
    current_mA, dT, a_p, a_o : ndarray (N,)
        Current (mA), T - T0 (degC), cross inputs (g).

    Returns
    -------
    (a_i, b, s1) : ndarray (N,) each
        a_i in g, b = dF/da_i (dimensionless), s1 = K1(T) in mA/g.
    """
    P = dict(zip(PARAMETERS, th))
    s1, c0, lin = _terms(th, dT, a_p, a_o)
    y = current_mA / s1 - c0
    k2, k3 = P["k2"], P["k3"]
    a = y / lin
    for _ in range(30):
        b = lin + a * (2.0 * k2 + 3.0 * k3 * a)
        step = (a * (lin + a * (k2 + k3 * a)) - y) / b
        a = a - step
        if np.all(np.abs(step) <= 1e-15 * np.maximum(1.0, np.abs(a))):
            break
    b = lin + a * (2.0 * k2 + 3.0 * k3 * a)
    return a, b, s1


def jacobian(th, current_mA, dT, a_i, a_p, a_o, s1):
    """dF/dtheta of F = model(a_i)/K1(T) - I/K1(T).

    Parameters
    ----------
    th : ndarray (p,)
        Parameter values in :data:`PARAMETERS` order.
    current_mA, dT, a_i, a_p, a_o, s1 : ndarray (N,)
        Current (mA), T - T0 (degC), accelerations (g), K1(T) (mA/g).

    Returns
    -------
    ndarray (p, N)
        g per parameter unit; rows in :data:`PARAMETERS` order, points last.
    """
    P = dict(zip(PARAMETERS, th))
    up, dn = np.maximum(dT, 0.0), np.minimum(dT, 0.0)
    q = current_mA / s1                                   # I / K1(T), g
    rel = q * (1e-6 / (1.0 + 1e-6 * _side((P["betaT1"], P["betaT2"]), dT) * dT))
    J = np.empty((len(PARAMETERS),) + a_i.shape)
    rows = dict(zip(PARAMETERS, J))
    rows["k0"][...] = 1.0
    np.divide(q, P["K1"], out=rows["K1"])
    np.multiply(a_i, a_i, out=rows["k2"])
    np.multiply(rows["k2"], a_i, out=rows["k3"])
    rows["deltaO"][...] = a_p
    rows["deltaP"][...] = a_o
    np.multiply(a_i, a_p, out=rows["deltaIP"])
    rows["lambdaT1"][...] = up
    rows["lambdaT2"][...] = dn
    np.multiply(rel, up, out=rows["betaT1"])
    np.multiply(rel, dn, out=rows["betaT2"])
    np.multiply(a_p, up, out=rows["gammaOT1"])
    np.multiply(a_p, dn, out=rows["gammaOT2"])
    np.multiply(a_o, up, out=rows["gammaPT1"])
    np.multiply(a_o, dn, out=rows["gammaPT2"])
    return J


def _factor(C, mt):
    """A (m, p) with sum((A @ J)**2, axis=0) = J'CJ + sum((mt * J)**2) for every J."""
    w, V = np.linalg.eigh(C)
    keep = w > 0.0                                      # C = A'A (C is PSD)
    A = np.sqrt(w[keep])[:, None] * V.T[keep]
    nz = np.flatnonzero(mt)
    D = np.zeros((nz.size, mt.size))
    D[np.arange(nz.size), nz] = mt[nz]
    return np.vstack([A, D])


#: Points per block of the uncertainty's products (cache-sized).
BLOCK = 1 << 14


def outside(comp, temperature_C, a_i, a_p, a_o):
    """Masks of the points outside the tested domain.

    Parameters
    ----------
    comp : dict
        results.json ``compensation``.
    temperature_C, a_i, a_p, a_o : ndarray (N,)
        Temperature (degC) and accelerations (g).

    Returns
    -------
    (t_out, a_out) : ndarray of bool (N,) each
        Outside the tested temperature range; beyond +-1.2 g on an axis.
    """
    lo, hi = comp["temperature_range_C"]
    T = np.asarray(temperature_C, dtype=float)
    t_out = ~((T >= lo) & (T <= hi))
    a_out = ~((np.abs(a_i) <= A_LIMIT_G) & (np.abs(a_p) <= A_LIMIT_G)
              & (np.abs(a_o) <= A_LIMIT_G))
    return t_out, a_out


def flag_codes(t_out, a_out):
    """Per point, the flag codes (``;``-separated, "" inside the tested domain).

    Parameters
    ----------
    t_out, a_out : ndarray of bool (N,)
        :func:`outside`.

    Returns
    -------
    ndarray of str (N,)
    """
    t_out, a_out = np.atleast_1d(t_out), np.atleast_1d(a_out)
    codes = np.full(t_out.shape, "", dtype=object)
    for i in np.flatnonzero(t_out | a_out):
        codes[i] = ";".join(c for c, m in ((FLAG_TEMPERATURE, t_out[i]),
                                           (FLAG_ACCELERATION, a_out[i])) if m)
    return codes


def _refuse(comp, t_out, a_out, T, a_i, a_p, a_o):
    """Raise for the first point outside the tested domain."""
    t_out, a_out = np.atleast_1d(t_out), np.atleast_1d(a_out)
    T, a_i, a_p, a_o = (np.atleast_1d(x) for x in (T, a_i, a_p, a_o))
    i = int(np.flatnonzero(t_out | a_out)[0])
    lo, hi = comp["temperature_range_C"]
    if t_out[i]:
        why = f"temperature {T[i]:g} degC outside the tested range [{lo:g}, {hi:g}] degC"
    else:
        why = (f"acceleration beyond +-{A_LIMIT_G:g} g (a_i = {a_i[i]:.6g} g, a_p = "
               f"{a_p[i]:.6g} g, a_o = {a_o[i]:.6g} g)")
    raise CompensationError(f"point {i}: {why}; --extrapolate (extrapolate=True) to "
                            f"compute it anyway, flagged", index=i)


def compensate(results, current_mA, temperature_C, a_p_g=0.0, a_o_g=0.0,
               current_resolution_mA=0.0, extrapolate=False, flags=False,
               hysteresis_u_g=None):
    """Acceleration along IA and its standard uncertainty from current and temperature.

    Parameters
    ----------
    results : dict or path
        results.json of the accelerometer (with ``compensation``).
    current_mA : array_like
        Output current, mA.
    temperature_C : array_like
        Accelerometer temperature, degC.
    a_p_g, a_o_g : array_like, optional
        Accelerations along PA and OA (the cross inputs), g; default 0.
    current_resolution_mA : float, optional
        Resolution of the current reading (a rectangular term of full width
        one step: u = step / sqrt 12), mA.
    extrapolate : bool, optional
        Compute points outside the tested temperature range or beyond
        +-1.2 g instead of refusing them.
    flags : bool, optional
        Also return the per-point flag codes (:func:`flag_codes`).
    hysteresis_u_g : float, optional
        Standard uncertainty (g) of the bias from the hysteresis in use, in
        place of ``compensation.hysteresis_in_use.u_g`` (required when that is
        null: hT not measured).

    Returns
    -------
    (a_i_g, u_a_i_g[, flags]) : ndarray, ndarray[, ndarray of str]
        Acceleration along IA (g) and its standard uncertainty (g): the
        parameters' covariance, the model term, the hysteresis in use and the
        current resolution, through the analytic Jacobian of the inversion.

    Raises
    ------
    CompensationError
        Results without a compensation block; a point outside the tested
        domain (without ``extrapolate``).
    """
    comp = load(results)
    u_h = _hysteresis_u(comp, hysteresis_u_g)
    th, C, mt = _theta(comp)
    args = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                 (current_mA, temperature_C, a_p_g, a_o_g)))
    shape = args[0].shape
    I, T, a_p, a_o = (np.ravel(x) for x in args)     # 1-d inside, the callers' shape out
    dT = T - comp["reference_temperature_C"]
    a, b, s1 = invert(th, I, dT, a_p, a_o)
    t_out, a_out = outside(comp, T, a, a_p, a_o)
    if not extrapolate and (np.any(t_out) or np.any(a_out)):
        _refuse(comp, t_out, a_out, T, a, a_p, a_o)
    # da_i/dtheta = -dF/dtheta / b: the covariance and model terms in one product, in
    # blocks of points that stay in cache (a 10^6-point J is 120 MB)
    A = _factor(C, mt)
    var = np.empty_like(a)
    for k in range(0, a.size, BLOCK):
        sl = slice(k, k + BLOCK)
        M = np.einsum("mp,pn->mn", A, jacobian(th, I[sl], dT[sl], a[sl], a_p[sl], a_o[sl],
                                               s1[sl]))     # no BLAS: no thread pool
        var[sl] = np.einsum("ij,ij->j", M, M)
    u_I = float(current_resolution_mA) / math.sqrt(12.0) / s1   # g at the output
    u = np.sqrt(var + u_h * u_h + u_I * u_I) / np.abs(b)
    out = (a.reshape(shape), u.reshape(shape))
    return out + (flag_codes(t_out, a_out).reshape(shape),) if flags else out
