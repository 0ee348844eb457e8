"""Stand simulator, the item and the voltmeter: the truth model (eq. 1-4) and its scatter.

The true coefficients at a temperature (:func:`coefficients_at`, hinges of
:func:`hinge`), the output current they give at the dividing-head angles
(:func:`output_mA`), the per-serial scatter of a lot's truth (:func:`serial_truth`)
and the voltmeter's errors (:func:`voltmeter_reading`).  Split from
:mod:`accelcal.simulate` (which re-exports these names; its docstring gives the error
model) to keep modules short; part of the simulator, outside ``code_sha256``.
"""
from __future__ import annotations

import copy

import numpy as np

from accelcal.science.model import inputs_g


def hinge(dT, s_above, s_below):
    """Continuous hinge: s_above*dT for dT > 0, s_below*dT for dT < 0.

    Parameters
    ----------
    dT : float or array_like
        Temperature from the reference, degC.
    s_above, s_below : float
        Slopes above and below the reference, (unit of the result) per degC.

    Returns
    -------
    numpy.ndarray
        The hinge, the slopes' unit times degC (0-d for a scalar ``dT``).
    """
    dT = np.asarray(dT, dtype=float)
    return np.where(dT > 0, s_above, s_below) * dT


def coefficients_at(truth, T_C, T0_C, mount):
    """True eq. 1 coefficients (mA units) of ``mount`` at temperature ``T_C``.

    Parameters
    ----------
    truth : dict
        Truth values (:data:`accelcal.simulate.DEFAULT_TRUTH` keys, the unit in each name).
    T_C, T0_C : float
        Item temperature and reference temperature, degC.
    mount : {"OA", "PA"}
        Mount (M is the O or the P misalignment, MiP in OA only).

    Returns
    -------
    dict of float
        K0 mA, K1 mA/g_n, K2 mA/g_n^2, K3 mA/g_n^3, M mA/g_n, MiP mA/g_n^2 (OA),
        and with cross-axis terms in ``truth`` Kcc mA/g_n^2, Kicc mA/g_n^3.
    """
    dT = T_C - T0_C
    rel = hinge(dT, truth["betaT1_ppm_per_degC"], truth["betaT2_ppm_per_degC"])
    if truth.get("betaT_curv_ppm_per_degC2"):
        rel = rel + truth["betaT_curv_ppm_per_degC2"] * dT**2
    K1 = truth["K1_mA_per_g"] * (1 + 1e-6 * rel)
    k0 = truth["k0_g"] + hinge(dT, truth["lambdaT1_g_per_degC"], truth["lambdaT2_g_per_degC"])
    if truth.get("lambdaT_curv_g_per_degC2"):
        k0 = k0 + truth["lambdaT_curv_g_per_degC2"] * dT**2
    if mount == "OA":
        d = truth["deltaO_rad"] + hinge(dT, truth["gammaOT1_rad_per_degC"],
                                        truth["gammaOT2_rad_per_degC"])
    else:
        d = truth["deltaP_rad"] + hinge(dT, truth["gammaPT1_rad_per_degC"],
                                        truth["gammaPT2_rad_per_degC"])
    c = {"K0": k0 * K1, "K1": K1, "K2": truth["k2_g_per_g2"] * K1,
         "K3": truth["k3_g_per_g3"] * K1, "M": d * K1}
    if mount == "OA":
        c["MiP"] = truth["deltaIP_g_per_g2"] * K1
    kc, kic = (("Kpp_g_per_g2", "Kipp_g_per_g3") if mount == "OA"
               else ("Koo_g_per_g2", "Kioo_g_per_g3"))
    if truth.get(kc) or truth.get(kic):
        # cross-axis terms on the mount's cross input (a_P in OA, a_O in PA), mA units
        c["Kcc"] = truth.get(kc, 0.0) * K1
        c["Kicc"] = truth.get(kic, 0.0) * K1
    return {k: float(v) for k, v in c.items()}


def output_mA(c, gamma, mount, theta_rad):
    """Eq. 1 output current (mA) at true dividing-head angles ``theta_rad``.

    Parameters
    ----------
    c : dict
        :func:`coefficients_at` result (mA units).
    gamma : float
        g_local / g_n, dimensionless.
    mount : {"OA", "PA"}
        Mount.
    theta_rad : array_like
        Dividing-head angles, rad.

    Returns
    -------
    numpy.ndarray
        Output current, mA.
    """
    ai, aP, aO = inputs_g(gamma, mount, theta_rad)
    y = c["K0"] + c["K1"] * ai + c["K2"] * ai**2 + c["K3"] * ai**3
    y = y + c["M"] * (aP if mount == "OA" else aO)
    if mount == "OA":
        y = y + c["MiP"] * ai * aP
    if "Kcc" in c:
        x = aP if mount == "OA" else aO
        y = y + c["Kcc"] * x**2 + c["Kicc"] * ai * x**2
    return y


def serial_truth(base_truth, rng, spread=True):
    """Per-serial truth: the base values, scattered as in a production lot.

    Parameters
    ----------
    base_truth : dict
        The lot's truth.
    rng : numpy.random.Generator
        The draws (std: K1 2 %, k0 0.5 mg_n, deltaO/P 0.2 mrad, betaT 20 ppm/degC).
    spread : bool
        Scatter (False: a copy of ``base_truth``).

    Returns
    -------
    dict
        A new truth dict.
    """
    tr = copy.deepcopy(base_truth)
    if spread:
        tr["K1_mA_per_g"] *= 1 + rng.normal(0, 0.02)
        tr["k0_g"] += rng.normal(0, 5e-4)
        for k in ("deltaO_rad", "deltaP_rad"):
            tr[k] += rng.normal(0, 2e-4)
        for k in ("betaT1_ppm_per_degC", "betaT2_ppm_per_degC"):
            tr[k] += rng.normal(0, 20)
    return tr


def voltmeter_reading(volt_V, stand):
    """What a voltmeter with offset, gain and resolution (EXTENSIONS) shows for ``volt_V``.

    Parameters
    ----------
    volt_V : array_like
        True voltages, V.
    stand : dict
        Stand (the ``voltmeter_*`` keys of :data:`accelcal.simulate.EXTENSIONS`).

    Returns
    -------
    numpy.ndarray
        The readings, V.
    """
    v = np.asarray(volt_V, dtype=float)
    if stand.get("voltmeter_gain"):
        v = v * (1.0 + stand["voltmeter_gain"])
    if stand.get("voltmeter_polarity_gain"):
        v = v * (1.0 + stand["voltmeter_polarity_gain"] * np.sign(v))
    if stand.get("voltmeter_linearity_V"):
        # a curve over the range: zero at 0 V, +-L within the 10 V range
        v = v + stand["voltmeter_linearity_V"] * np.sin(np.pi * v / 10.0)
    if stand.get("voltmeter_offset_V"):
        v = v + stand["voltmeter_offset_V"]
    q = stand.get("voltmeter_resolution_V")
    if q:
        v = np.round(v / q) * q
    return v
