"""Model terms of the temperature model from the product type's curvature (issue 23).

The hinge (piecewise linear in dT) is the certificate's model; a real AL-15
bends.  ``uncertainty.temperature_curvature`` states the product type's
curvature per series as a standard uncertainty c (k0 in g/degC^2, K1 in
ppm/degC^2 relative to K1(T0), deltaO and deltaP in rad/degC^2; default from the
validation study's ``curved5`` scenario, docs/uncertainty.md "Model
uncertainty").  From it, for this serial's own run temperatures:

* the value at T0 (k0, K1, deltaO, deltaP and their mA forms K0, MO, MP): the
  hinge's response to a curvature c dT^2, H[0] @ (c dT^2) with H the serial's
  hinge operator (with five setpoints -40..80 degC: -300 degC^2 x c, the
  intercept a hinge puts below a parabola; with three setpoints ~0, the T0 run
  fixes it).  Always: the lack-of-fit test cannot see a curvature hidden in the
  runs' temperature uncertainty (``curved5``: K1 -0.8 u without it);
* a slope whose side of T0 has a single setpoint (curvature not testable there):
  the chord to that setpoint errs as a description of the side by c (D - dT) at
  dT, between 0 and c D (D the side's span): rectangular, u = c D / sqrt 12.  A
  side with two or more setpoints has the hinge lack of fit instead
  (:func:`accelcal.uncertainty.propagation.lack_of_fit`).

Each term is one standard normal draw per Monte Carlo draw, shared by the keys
it acts on (k0 and K0 = k0 K1 move together): :func:`terms` returns groups.
"""
from __future__ import annotations

import math

import numpy as np

from .mc_problem import series_set

#: series -> (config key, scale to the series unit, keys of the value at T0 with their
#: factor: "K1" means times K1(T0), slope keys above / below)
SERIES = {
    "k0": ("k0_g_per_degC2", 1.0, {"k0": None, "K0": "K1"}, ("lambdaT1", "lambdaT2")),
    "K1": ("K1_ppm_per_degC2", 1e-6, {"K1": "K1"}, ("betaT1", "betaT2")),
    "deltaO": ("deltaO_rad_per_degC2", 1.0, {"deltaO": None, "MO": "K1"},
               ("gammaOT1", "gammaOT2")),
    "deltaP": ("deltaP_rad_per_degC2", 1.0, {"deltaP": None, "MP": "K1"},
               ("gammaPT1", "gammaPT2")),
}


def terms(P, ucfg):
    """Model-term groups of one serial.

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
    ucfg : dict
        ``uncertainty`` section (``temperature_curvature``).

    Returns
    -------
    list of dict
        One group per independent term: {coefficient key: standard uncertainty in
        the key's unit}; the keys of a group move together (one draw).
    """
    cfg = ucfg.get("temperature_curvature") or {}
    K1 = float(np.mean(P.beta_s[:, 1]))
    out = []
    for name, (ckey, scale, at_t0, slopes) in SERIES.items():
        c = float(cfg.get(ckey, 0.0))
        idx = P.sets[series_set(name)]
        if c <= 0 or idx.size == 0:
            continue
        dT = P.dT[idx]
        H = P.H[series_set(name)]
        b0 = abs(float(H[0] @ (c * scale * dT ** 2)))
        if b0 > 0:
            out.append({key: b0 * (K1 if f == "K1" else 1.0) for key, f in at_t0.items()})
        for j, key in enumerate(slopes):
            side = dT > 0.5 if j == 0 else dT < -0.5
            sps = {P.setpoints[i] for i, s in zip(idx, side) if s}
            if len(sps) == 1 and np.isfinite(H[j + 1, 0]):
                D = float(np.max(np.abs(dT[side])))
                out.append({key: c * D / math.sqrt(12.0)})
    return out


def per_key(groups):
    """{key: standard uncertainty} of the groups (root-sum-square over groups).

    Parameters
    ----------
    groups : list of dict
        :func:`terms`.

    Returns
    -------
    dict {key: standard uncertainty in the key's unit}
    """
    acc = {}
    for g in groups:
        for key, u in g.items():
            acc[key] = math.hypot(acc.get(key, 0.0), u)
    return acc
