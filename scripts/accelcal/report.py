"""Certificate and lot-summary contexts (tables, plots) for the templates."""
from __future__ import annotations

import numpy as np

from . import certificate, plots, temperature

COEFF_ROWS = [
    ("K0", "bias of the conversion function"), ("K1", "scale factor"),
    ("K2", "second-order nonlinearity"), ("K3", "third-order nonlinearity"),
    ("MO", "cross term on a_P (mount OA)"), ("MP", "cross term on a_O (mount PA)"),
    ("MiP", "cross-coupling on a_i*a_P"), ("k0", "bias"), ("k2", "K2/K1"), ("k3", "K3/K1"),
    ("deltaO", "base-plane error on a_P"), ("deltaP", "base-plane error on a_O"),
    ("deltaIP", "MiP/K1"),
]
TEMP_ROWS = [
    ("lambdaT1", "bias temperature coefficient, dT > 0"),
    ("lambdaT2", "bias temperature coefficient, dT < 0"),
    ("betaT1", "scale-factor temperature coefficient, dT > 0"),
    ("betaT2", "scale-factor temperature coefficient, dT < 0"),
    ("gammaOT1", "deltaO temperature coefficient, dT > 0"),
    ("gammaOT2", "deltaO temperature coefficient, dT < 0"),
    ("gammaPT1", "deltaP temperature coefficient, dT > 0"),
    ("gammaPT2", "deltaP temperature coefficient, dT < 0"),
    ("hT", "temperature hysteresis of the bias"),
]
RANDOM_ROWS = [
    ("k0L", "launch-to-launch non-repeatability"), ("gammaD", "drift rate"),
    ("k0D", "drift over the horizon"), ("k0F", "fluctuation about the drift line"),
    ("k0_random", "random bias error (eq. 3)"), ("k1", "scale-factor instability"),
    ("p", "threshold (noise)"), ("bias_instability", "bias instability (Allan)"),
]


def issue_date(meta, cfg):
    """Issue date: configured, else the test date (never the wall clock)."""
    return cfg.get("certificate", {}).get("issue_date") or meta["test_date"]


def round_to_U(value, U):
    """(value, U) as strings: U to two significant digits, value to match (GUM 7.2.6)."""
    if value is None:
        return "–", "–"
    if U is None or U <= 0 or not np.isfinite(U):
        return f"{value:.7g}", "–"
    e = int(np.floor(np.log10(U))) - 1
    q = 10.0 ** e
    Ur = round(U / q) * q
    dec = max(0, -e)
    if dec > 12 or abs(value) >= 1e5 or (value != 0 and abs(value) < 1e-4):
        # scientific form sharing the exponent of the value
        ex = int(np.floor(np.log10(abs(value)))) if value != 0 else e
        s = 10.0 ** ex
        d = max(0, ex - e)
        return f"{value / s:.{d}f}e{ex}", f"{Ur / s:.{d}f}e{ex}"
    return f"{value:.{dec}f}", f"{Ur:.{dec}f}"


def table_rows(coeffs, rows):
    out = []
    for key, label in rows:
        e = coeffs.get(key)
        if e is None:
            continue
        v, u = round_to_U(e.get("value"), e.get("U"))
        out.append({"key": key, "label": label, "value": v, "U": u, "unit": e["unit"],
                    "k": e.get("k"), "reason": e.get("reason")})
    return out


def temperature_plots(out):
    tm = out["tmodels"]
    figs = []
    for name, ylabel, scale in (("k0", "bias k0, mg", 1e3), ("K1", "scale factor K1, mA/g", 1.0)):
        h = tm[name]
        dT = np.asarray(h["dT_C"])
        xs = np.linspace(min(dT.min(), 0), max(dT.max(), 0), 61)
        ys = temperature.hinge_eval(xs, h["value_at_T0"], h["slope_above"], h["slope_below"])
        series = [{"x": xs, "y": ys * scale, "label": "hinge fit", "style": "line"},
                  {"x": dT, "y": np.asarray(h["y"]) * scale, "label": "tumble runs",
                   "style": "points"}]
        hy = out.get("hysteresis")
        if name == "k0" and hy and hy.get("bins_C"):
            T0 = out["results"]["reference_temperature_C"]
            b = np.asarray(hy["bins_C"]) - T0
            off = 0.0
            # the ramp is in position 3 (reads k0 + deltaO*g): shift onto the k0 scale
            if "deltaO" in tm:
                off = float(tm["deltaO"]["value_at_T0"]) * out["gamma"]
            series.append({"x": b, "y": (np.asarray(hy["up_g"]) - off) * scale,
                           "label": "ramp, heating", "style": "line"})
            series.append({"x": b, "y": (np.asarray(hy["down_g"]) - off) * scale,
                           "label": "ramp, cooling", "style": "line"})
        figs.append(plots.svg_plot(series, "dT = T - T0, degC", ylabel))
    return figs


def stability_plots(out):
    figs = []
    st = out["stability"]
    L = out["launches_g"]
    if not L:
        return figs
    i = st["details"].get("longest_launch", 0)
    t, b, T = L[i]
    th = (t - t[0]) / 3600.0
    g = st["coefficients"]["gammaD"]["value"] or 0.0
    c = st["details"].get("drift_intercept_g", float(np.mean(b)))
    figs.append(plots.svg_plot([{"x": th, "y": b * 1e3, "label": "bias", "style": "line"},
                                {"x": th[[0, -1]], "y": (c + g * th[[0, -1]]) * 1e3,
                                 "label": "drift line", "style": "line"}],
                               "time in launch, h", "output in position 3, mg",
                               f"longest stability launch (launch {i + 1})"))
    figs.append(plots.svg_plot([{"x": th, "y": T, "style": "line", "label": "temperature"}],
                               "time in launch, h", "temperature, degC"))
    al = out["results"].get("allan")
    if al:
        eb = list(zip(al["tau_s"], al.get("adev_lo_g", al["adev_g"]),
                      al.get("adev_hi_g", al["adev_g"])))
        figs.append(plots.svg_plot([{"x": al["tau_s"], "y": al["adev_g"], "style": "both",
                                     "label": "overlapping Allan deviation"}],
                                   "averaging time tau, s", "Allan deviation, g",
                                   logx=True, logy=True, errorbars=eb))
    return figs


def residual_rows(out):
    rows = []
    for r in out["runs"]:
        res_mean = r["lsq"]["residuals_mA"].mean(axis=0) / float(r["lsq"]["coeffs"]["K1"])
        rows.append({"run": f"{r['mount']} T{r['setpoint_C']:+d}",
                     "T": f"{r['temperature_C']:.2f}",
                     "res": [f"{x * 1e6:.1f}" for x in res_mean],
                     "rms": f"{float(r['lsq']['rms_residual_mA']) / float(r['lsq']['coeffs']['K1']) * 1e6:.1f}"})
    return rows


def certificate_context(res, out, meta, cfg):
    c = res["coefficients"]
    return {
        "r": res, "meta": meta, "cfg": cfg, "lab": cfg["laboratory"],
        "issue_date": issue_date(meta, cfg),
        "coeff_rows": table_rows(c, COEFF_ROWS),
        "temp_rows": table_rows(c, TEMP_ROWS),
        "random_rows": table_rows(c, RANDOM_ROWS),
        "residual_rows": residual_rows(out),
        "temp_plots": temperature_plots(out),
        "stab_plots": stability_plots(out),
        "runs": [{"mount": r["mount"], "setpoint": r["setpoint_C"],
                  "T": f"{r['temperature_C']:.2f}", "cycles": len(r["files"]),
                  "strokes": int(r["Y_mA"].shape[0]), **r["counts"]} for r in out["runs"]],
        "nav_block": nav_block(res),
        "budget": out.get("budget", {}),
    }


def nav_block(res):
    """Plain-text coefficient block for loading into the navigation system."""
    c = res["coefficients"]
    lines = [f"# {res['certificate_id']}  {res['product']} s/n {res['serial']}  lot {res['lot']}",
             f"# T0 = {res['reference_temperature_C']} degC, g in g_n = 9.80665 m/s^2"]
    for k, e in c.items():
        v = "null" if e["value"] is None else repr(e["value"])
        lines.append(f"{k:<17}= {v:<24} # {e['unit']}")
    return "\n".join(lines)


def certificate_pdf(res, out, meta, cfg, results_bytes):
    """PDF bytes of the certificate (results.json attached when configured)."""
    html = certificate.render_certificate(certificate_context(res, out, meta, cfg))
    return certificate.html_to_pdf(html)


def summary_html(ctx, cfg):
    rows = ctx["rows"]
    acc = [r for r in rows if r["status"] == "accepted"]
    figs = []
    for key, label, scale in (("K1", "K1, mA/g", 1.0), ("k0", "k0, mg", 1e3),
                              ("betaT1", "betaT1, ppm/degC", 1.0)):
        vals = [r["key"].get(key) for r in acc if r["key"].get(key) is not None]
        if vals:
            v = np.sort(np.asarray(vals) * scale)
            figs.append(plots.svg_plot([{"x": np.arange(1, v.size + 1), "y": v,
                                         "style": "points", "label": label}],
                                       "serial rank", label, f"distribution of {key}",
                                       width=300, height=200))
    n_pass = sum(1 for r in acc if r.get("verdict") == "pass")
    ctx = {**ctx, "figs": figs, "n_total": len(rows), "n_accepted": len(acc),
           "n_pass": n_pass, "yield_pct": (100.0 * n_pass / len(rows)) if rows else 0.0}
    return certificate.render_summary(ctx)
