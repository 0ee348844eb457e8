"""What a simulator truth makes the pipeline report: the composites of a single-plane tumble.

Part of the simulator (:mod:`accelcal.simulate`), not of the product (outside
``code_sha256``): the validation study and the tests compare the reported coefficients
with :func:`reported_truth`.  Units as results.json (mA, g, ppm, rad, per degC).
"""
from __future__ import annotations

import functools

import numpy as np

from accelcal.science import temperature
from accelcal.science.model import G_N_M_S2
from accelcal.simulate import DEFAULT_STAND, EXTENSIONS, coefficients_at


def reported_truth(truth, stand=None):
    """What each coefficient the pipeline reports estimates, for a simulator truth.

    An 8-point single-plane tumble cannot separate the cross-axis terms from
    eq. 1's: with x the mount's cross input (a_P in OA, a_O in PA) and
    x^2 = gamma^2 - a_i^2, a term Kcc*x^2 + Kicc*a_i*x^2 is exactly
    Kcc*gamma^2 + Kicc*gamma^2*a_i - Kcc*a_i^2 - Kicc*a_i^3.  So each mount's
    least-squares run coefficients (mA units) are the composites

        K0' = K0 + Kcc*g^2,  K1' = K1 + Kicc*g^2,  K2' = K2 - Kcc,  K3' = K3 - Kicc

    (g = g_local/g_n; M, MiP unchanged).  The reported values follow the
    pipeline's definitions from them (issue 11: the reported ratios are fitted
    per run): K1 at T0 is fitted over the runs of both mounts, so its truth is
    the mean of the tested mounts' composite K1' (equal run sets); k0, k2, k3
    the mean over the mounts of each mount's composite ratio K0'/K1', K2'/K1',
    K3'/K1'; deltaO, deltaIP, deltaP the mount's M/K1', MiP/K1'; and the mA
    values K0, K2, K3, MO, MiP, MP those ratios times the joint K1.  (The
    older definition, ratios of the mA fits, differs from this only by
    products of the mounts' differences, < 1e-9 relative for tens of ug/g^n,
    and not at all when Kipp = Kioo.)  The values at T0 are the true
    composites at exactly T0.  A temperature slope's truth is the slope of the
    least-squares hinge fit of the noise-free composite per-run series at the
    nominal setpoints (the hinge's best description of a curved response; the
    true slope when the response is piecewise linear); betaT is relative to
    the true K1(T0).

    Returns
    -------
    dict
        {key: value} in results.json units for the MC_KEYS coefficients.
    """
    st = {**EXTENSIONS, **DEFAULT_STAND, **(stand or {})}
    T0 = float(st["reference_temperature_C"])
    g2 = (st["g_local_m_s2"] / G_N_M_S2) ** 2

    def composite(mount, T):
        c = coefficients_at(truth, T, T0, mount)
        kc, kic = c.get("Kcc", 0.0), c.get("Kicc", 0.0)
        out = {"K0": c["K0"] + kc * g2, "K1": c["K1"] + kic * g2, "K2": c["K2"] - kc,
               "K3": c["K3"] - kic, "M": c["M"]}
        if mount == "OA":
            out["MiP"] = c["MiP"]
        return out

    mounts = list(st["mounts"])
    at = {m: composite(m, T0) for m in mounts}
    K1 = float(np.mean([at[m]["K1"] for m in mounts]))
    t = {"K1": K1}
    for big, small in (("K0", "k0"), ("K2", "k2"), ("K3", "k3")):
        t[small] = float(np.mean([at[m][big] / at[m]["K1"] for m in mounts]))
        t[big] = t[small] * K1
    if "OA" in at:
        t.update(deltaO=at["OA"]["M"] / at["OA"]["K1"], deltaIP=at["OA"]["MiP"] / at["OA"]["K1"])
        t.update(MO=t["deltaO"] * K1, MiP=t["deltaIP"] * K1)
    if "PA" in at:
        t["deltaP"] = at["PA"]["M"] / at["PA"]["K1"]
        t["MP"] = t["deltaP"] * K1
    slopes = functools.partial(_hinge_slopes, composite, st["setpoints_C"], T0)
    t["lambdaT1"], t["lambdaT2"] = slopes(mounts, lambda c: c["K0"] / c["K1"])
    b1, b2 = slopes(mounts, lambda c: c["K1"])
    t["betaT1"], t["betaT2"] = b1 * 1e6 / K1, b2 * 1e6 / K1
    if "OA" in at:
        t["gammaOT1"], t["gammaOT2"] = slopes(["OA"], lambda c: c["M"] / c["K1"])
    if "PA" in at:
        t["gammaPT1"], t["gammaPT2"] = slopes(["PA"], lambda c: c["M"] / c["K1"])
    return t


def _hinge_slopes(composite, setpoints_C, T0_C, mounts, quantity):
    """Hinge slopes (above, below T0) of a noise-free composite series, per degC.

    Parameters
    ----------
    composite : callable
        ``composite(mount, T_C)`` -> the mount's composite run coefficients at T_C.
    setpoints_C : list of float
        Nominal chamber setpoints, degC.
    T0_C : float
        Reference temperature, degC.
    mounts : list of str
        Mounts whose runs enter the fit.
    quantity : callable
        Composite coefficients -> the fitted quantity (its unit per degC is the slope's).

    Returns
    -------
    (float, float)
        Slope above and below T0, in the quantity's unit per degC.
    """
    dT, y = [], []
    for m in mounts:
        for sp in setpoints_C:
            dT.append(float(sp) - T0_C)
            y.append(quantity(composite(m, float(sp))))
    h = temperature.hinge_fit(np.array(dT), np.array(y))
    return float(h["slope_above"]), float(h["slope_below"])
