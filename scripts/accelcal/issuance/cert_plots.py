"""The certificate's plots: temperature models and hysteresis (paper Fig. 3), stability
launch and Allan deviation (Fig. 4), and the row of images with their HTML lettering.

Values as results.json states them (g, mA/g, degC, s); the plots print mg, ug and ppm
where the axis labels say so.
"""
from __future__ import annotations

import numpy as np

from ..science import temperature
from . import cert_render, plot_lettering, plots


def _hinge_curve(h):
    """(x, y) of a hinge fit: its two segments through T0 (degC, unit of the fit)."""
    dT = np.asarray(h["dT_C"], dtype=float)
    xs = np.array([min(dT.min(), 0.0), 0.0, max(dT.max(), 0.0)])
    return xs, temperature.hinge_eval(xs, h["value_at_T0"], h["slope_above"],
                                      h["slope_below"])


def _mount_points(h, scale, label_fmt="runs, mount {}"):
    """Run values of a hinge fit (times ``scale``) as point series, one per mount."""
    dT = np.asarray(h["dT_C"], dtype=float)
    y = np.asarray(h["y"], dtype=float) * scale
    mounts = [m for m, _ in h.get("runs", [])] or ["OA"] * dT.size
    pts = []
    for m, col in (("OA", "#c0392b"), ("PA", "#2e7d32")):
        sel = np.array([x == m for x in mounts])
        if sel.any():
            pts.append({"x": dT[sel], "y": y[sel], "label": label_fmt.format(m),
                        "style": "points", "color": col})
    return pts


def temperature_plots(record, lettering="html"):
    """Certificate plots in the spirit of the paper's Fig. 3.

    1. bias k0 (mg) vs dT with the hinge fit, the tumble runs and the
       thermal-ramp hysteresis loop (heating and cooling legs), hT in the title;
    2. scale factor K1 (mA/g) vs dT with the hinge fit and the runs.

    The ramp is recorded in position 3 of mount OA, which reads
    k0(T) + deltaO(T) * g_local/g_n: the deltaO hinge model is subtracted so
    the loop sits on the k0 scale.  The base-plane errors' models are in the
    temperature-model table (and in results.json ``temperature_models``).

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The evaluated record (its ``tmodels``, ``hysteresis``, ``gamma`` and results).
    lettering : str
        As :func:`accelcal.issuance.plots.svg_plot`: "html" (the certificate) or "svg".

    Returns
    -------
    list
        Two :class:`accelcal.issuance.plot_lettering.Figure` ("html") or SVG texts ("svg").
    """
    tm = record.tmodels
    res = record.results
    c = res["coefficients"]
    T0 = res["reference_temperature_C"]
    figs = []

    def val(k, scale=1.0, fmt="{:.3g}"):
        v = c.get(k, {}).get("value")
        return "n/a" if v is None else fmt.format(v * scale)

    hy = record.hysteresis or {}
    legs = [lg for lg in hy.get("legs", []) if lg.get("T_C")]
    # 1. k0 vs dT with the ramp's loop
    h = tm["k0"]
    xs, ys = _hinge_curve(h)
    series = [{"x": xs, "y": ys * 1e3, "label": "hinge fit", "style": "line",
               "color": "#1f4e79"}]
    series += _mount_points(h, 1e3)
    done = set()
    for lg in legs:
        x = np.asarray(lg["T_C"], dtype=float) - T0
        y = np.asarray(lg["bias_g"], dtype=float)
        if "deltaO" in tm:
            d = tm["deltaO"]
            y = y - record.gamma * temperature.hinge_eval(
                x, d["value_at_T0"], d["slope_above"], d["slope_below"])
        direction = lg["direction"]
        series.append({"x": x, "y": y * 1e3, "style": "line", "dash": direction == "cooling",
                       "color": "#b9770e" if direction == "heating" else "#8e44ad",
                       "label": None if direction in done else f"ramp, {direction}"})
        done.add(direction)
    title = f"k₀: λT1 = {val('lambdaT1', 1e6)}, λT2 = {val('lambdaT2', 1e6)} µg/°C"
    if legs:
        title += f"; hT = {val('hT', 1e6)} µg"
    figs.append(plots.svg_plot(series, "ΔT = T − T₀, °C", "bias k₀, mg", title,
                               lettering=lettering))
    # 2. K1 vs dT
    h = tm["K1"]
    xs, ys = _hinge_curve(h)
    figs.append(plots.svg_plot(
        [{"x": xs, "y": ys, "label": "hinge fit", "style": "line", "color": "#1f4e79"}]
        + _mount_points(h, 1.0),
        "ΔT = T − T₀, °C", "scale factor K₁, mA/g",
        f"K₁: βT1 = {val('betaT1', 1, '{:.1f}')}, βT2 = {val('betaT2', 1, '{:.1f}')} ppm/°C",
        lettering=lettering))
    return figs


def stability_plots(record, lettering="html"):
    """Certificate plots in the spirit of the paper's Fig. 4.

    1. bias record of the longest launch (deviation from its mean, ug) with
       the drift line, the window means used for sigma_F and, on the right
       axis, the temperature record (degC);
    2. overlapping Allan deviation (g) on log-log axes with confidence bars,
       the white-noise line N/sqrt(tau), the flicker floor 0.664*B and the
       minimum marked.

    The launch means behind k0L are in the random-components table (and in
    results.json).  ``lettering``: as in :func:`temperature_plots`.

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The evaluated record.
    lettering : str
        As :func:`accelcal.issuance.plots.svg_plot`.

    Returns
    -------
    list
        Two :class:`accelcal.issuance.plot_lettering.Figure` ("html") or SVG texts ("svg"):
        the longest launch and the Allan deviation.
    """
    figs = []
    st = record.stability
    L = record.launches_g
    if not L:
        return figs
    det = st["details"]
    i = det.get("longest_launch", 0)
    t, b, T = (np.asarray(x, dtype=float) for x in L[i])
    th = (t - t[0]) / 3600.0
    mean = float(np.mean(b))
    g = st["coefficients"]["gammaD"]["value"] or 0.0
    c0 = det.get("drift_intercept_g", mean)
    series = [{"x": th, "y": (b - mean) * 1e6, "label": "bias", "style": "line",
               "color": "#9bb0c8"},
              {"x": th[[0, -1]], "y": (c0 + g * th[[0, -1]] - mean) * 1e6,
               "label": f"drift line, γD = {g * 1e6:.2f} µg/h", "style": "line",
               "color": "#c0392b"}]
    wm = np.asarray(det.get("window_means_g", []), dtype=float)
    if wm.size:
        w_h = det["window_s"] / 3600.0
        tw = (np.arange(wm.size) + 0.5) * w_h
        series.append({"x": tw, "y": (wm + c0 + g * tw - mean) * 1e6, "style": "line",
                       "color": "#2e7d32", "label": f"{det['window_s']:g} s window means"})
    # temperature as 60 bin means (the record's own resolution steps are noise here), in
    # the lower part of the frame (an undrawn point widens the right-hand axis upwards)
    nb = min(60, T.size)
    edges = np.linspace(0, T.size, nb + 1).astype(int)
    tb = np.array([th[a:b_].mean() for a, b_ in zip(edges[:-1], edges[1:])])
    Tb = np.array([T[a:b_].mean() for a, b_ in zip(edges[:-1], edges[1:])])
    series.append({"x": tb, "y": Tb, "style": "line", "axis": 2, "color": "#b9770e",
                   "label": "temperature (right axis)"})
    span = max(float(Tb.max() - Tb.min()), 0.01)
    series.append({"x": [tb[0]], "y": [float(Tb.max()) + 1.5 * span], "style": "none",
                   "axis": 2})
    figs.append(plots.svg_plot(series, "time in launch, h",
                               f"bias − {mean * 1e3:.4f} mg, µg",
                               f"longest stability launch (launch {i + 1})",
                               y2label="temperature, °C", lettering=lettering))
    al = st.get("allan")
    if al:
        tau = np.asarray(al["tau_s"], dtype=float)
        ad = np.asarray(al["adev_g"], dtype=float)
        eb = list(zip(al["tau_s"], al.get("adev_lo_g", al["adev_g"]),
                      al.get("adev_hi_g", al["adev_g"])))
        series = [{"x": tau, "y": ad, "style": "both", "label": "overlapping ADEV, "
                   f"{100 * al.get('ci', 0.683):.0f} % intervals"}]
        N = al.get("white_noise_g_per_sqrt_Hz")
        if N:
            series.append({"x": tau, "y": N / np.sqrt(tau), "style": "line", "dash": True,
                           "label": f"white noise N/√τ, N = {N * 1e6:.2f} µg/√Hz"})
        B = al.get("bias_instability_g")
        if B:
            series.append({"x": tau[[0, -1]], "y": [0.664 * B] * 2, "style": "line",
                           "dash": True, "label": f"floor 0.664 B, B = {B * 1e6:.2f} µg"
                           + ("" if al.get("floor_resolved", True) else " (upper bound)")})
            series.append({"x": [al["adev_min_tau_s"]], "y": [al["adev_min_g"]],
                           "style": "points", "color": "#000000"})
        figs.append(plots.svg_plot(series, "averaging time τ, s", "Allan deviation, g",
                                   f"Allan deviation of launch {i + 1}",
                                   logx=True, logy=True, errorbars=eb, lettering=lettering))
    return figs


#: width of a plot on the certificate, pt, and the gap between the two of a row: 49 % and
#: 2 % of the A4 text width (210 mm less the 15 mm margins of templates/certificate.css:
#: 510.2 pt), a little less so the row fits on one line (``img.plot`` there)
CERT_PLOT_WIDTH_PT = 250.0
CERT_PLOT_GAP_PT = 10.2


def plot_images(figs):
    """The certificate's row of plots: ``{"images": [{"src", "name", "data"}], "labels"}``.

    ``figs`` are :class:`accelcal.issuance.plot_lettering.Figure`: their SVG is served to
    the render from memory; ``labels`` is the HTML of their labels set as text over the images
    (:func:`accelcal.issuance.plot_lettering.row_html`, the images ``CERT_PLOT_WIDTH_PT`` wide and
    ``CERT_PLOT_GAP_PT`` apart, as the stylesheet draws them).

    Parameters
    ----------
    figs : list of accelcal.issuance.plot_lettering.Figure
        The row's plots.

    Returns
    -------
    dict
        ``images`` [{"src", "name", "data"}] served from memory, and ``labels`` (HTML).
    """
    images = []
    for f in figs:
        name, data = cert_render.svg_asset(f.svg)
        images.append({"src": f"{cert_render.GENERATED}/{name}", "name": name, "data": data})
    return {"images": images,
            "labels": plot_lettering.row_html(figs, CERT_PLOT_WIDTH_PT, CERT_PLOT_GAP_PT)}
