"""The certificate's section "For the navigation system" (issue 24).

From results.json ``compensation`` (:mod:`accelcal.science.compensation`): the
compensation equation, the correlation matrix of its parameters (a compact
lower-triangle table in percent) and a plot of the expanded uncertainty of the
compensated acceleration at +1 g, 0 g and -1 g over the tested temperature
range.  Numbers are formatted here; the template only places them.
"""
from __future__ import annotations

import math

import numpy as np
from markupsafe import Markup

from ..science import compensation as cp
from . import plots

#: Display symbols of the parameters (certificate), in :data:`compensate.PARAMETERS` order.
SYMBOLS = {"k0": "k₀", "K1": "K₁", "k2": "k₂", "k3": "k₃", "deltaO": "δO", "deltaP": "δP",
           "deltaIP": "δiP", "lambdaT1": "λT1", "lambdaT2": "λT2", "betaT1": "βT1",
           "betaT2": "βT2", "gammaOT1": "γOT1", "gammaOT2": "γOT2", "gammaPT1": "γPT1",
           "gammaPT2": "γPT2"}

#: The equation as printed (the same model as ``compensation.model``; a<sub>i</sub>: the
#: bundled fonts have no subscript i, templates/fonts).
EQUATION = Markup("I = K₁(1 + βT·ΔT·10⁻⁶)·[k₀ + λT·ΔT + a<sub>i</sub> + k₂a<sub>i</sub>² + "
                  "k₃a<sub>i</sub>³ + (δO + γOT·ΔT)·aₚ + (δP + γPT·ΔT)·aₒ + "
                  "δiP·a<sub>i</sub>aₚ]")

#: Accelerations (g) of the plot's curves.
PLOT_G = (1.0, 0.0, -1.0)
COVERAGE_K = 2.0


def correlation(comp):
    """Correlation matrix of ``compensation.covariance``.

    Parameters
    ----------
    comp : dict
        results.json ``compensation``.

    Returns
    -------
    ndarray (p, p)
        NaN where a parameter's u is 0.
    """
    C = np.asarray(comp["covariance"], dtype=float)
    s = np.sqrt(np.diag(C))
    with np.errstate(invalid="ignore", divide="ignore"):
        return C / np.outer(s, s)


def correlation_rows(comp):
    """The lower-triangle correlation table, in percent.

    Parameters
    ----------
    comp : dict
        results.json ``compensation``.

    Returns
    -------
    (header, rows, align)
        For :func:`accelcal.issuance.cert_render.text_table`.
    """
    R = correlation(comp)
    names = [SYMBOLS[p] for p in comp["parameters"]]
    rows = []
    for i, n in enumerate(names):
        cells = ["–" if not math.isfinite(R[i, j]) else f"{round(100 * R[i, j]) + 0:d}"
                 for j in range(i + 1)]      # + 0: no "-0"
        rows.append([n] + cells + [""] * (len(names) - i - 1))
    return [[""] + names], rows, "l" + "r" * len(names)


def u_curves(res, n=25):
    """U = 2u of the compensated a_i at each of :data:`PLOT_G` over the tested range.

    Without a measured hT the hysteresis in use is left out (the text says so).

    Parameters
    ----------
    res : dict
        results.json (with ``compensation``).
    n : int, optional
        Temperatures over the range (T0 is added).

    Returns
    -------
    (T, U) : ndarray, {g: ndarray}
        Temperatures (degC) and U in g per acceleration (g).
    """
    comp = res["compensation"]
    u_h = comp["hysteresis_in_use"]["u_g"] or 0.0
    lo, hi = comp["temperature_range_C"]
    T = np.linspace(lo, hi, n)
    T = np.union1d(T, [comp["reference_temperature_C"]])   # the hinge's corner
    out = {}
    for g in PLOT_G:
        current = cp.current(res, np.full_like(T, g), T)
        _, u = cp.compensate(res, current, T, hysteresis_u_g=u_h)
        out[g] = COVERAGE_K * u
    return T, out


def u_plot(res, lettering="html"):
    """The plot of U(a_i) over the tested range.

    Parameters
    ----------
    res : dict
        results.json (with ``compensation``).
    lettering : {"html", "svg"}
        As :func:`accelcal.issuance.plots.svg_plot`.

    Returns
    -------
    accelcal.issuance.plot_lettering.Figure or str
    """
    T, U = u_curves(res)
    colors = {1.0: "#c0392b", 0.0: "#1f4e79", -1.0: "#2e7d32"}
    series = [{"x": T, "y": U[g] * 1e6, "style": "line", "color": colors[g],
               "dash": g < 0, "label": f"a_i = {g:+.0f} g" if g else "a_i = 0 g"}
              for g in PLOT_G]
    return plots.svg_plot(series, "temperature T, °C", "U(a_i), µg (k = 2)", ymin=0.0,
                          lettering=lettering)


def context(res):
    """Template context of the section.

    Parameters
    ----------
    res : dict
        results.json.

    Returns
    -------
    dict or None
        Equation, range, correlation table, hysteresis text and the figure;
        None when results.json has no compensation block.
    """
    comp = res.get("compensation")
    if not comp:
        return None
    head, rows, align = correlation_rows(comp)
    u_h = comp["hysteresis_in_use"]["u_g"]
    nz = [(SYMBOLS[p], m) for p, m in zip(comp["parameters"], comp["model_term"]) if m]
    return {"equation": EQUATION, "T0": comp["reference_temperature_C"],
            "range": comp["temperature_range_C"], "limit_g": comp["acceleration_limit_g"],
            "corr_head": head, "corr_rows": rows, "corr_align": align,
            "u_hyst_ug": None if u_h is None else f"{u_h * 1e6:.3g}",
            "n_params": len(comp["parameters"]),
            "model_terms": ", ".join(s for s, _ in nz), "figure": u_plot(res)}
