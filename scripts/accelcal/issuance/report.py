"""Certificate and lot-summary contexts (tables, plots) for the templates."""
from __future__ import annotations

import numpy as np

from ..science import temperature
from ..uncertainty import conformity
from . import cert_pdf, cert_render, cert_signing, plots
from .formatting import round_to_U, with_budget_tables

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


def common_k(coeffs, rows):
    """The coverage factor shared by every row with a U (as printed), else None."""
    ks = {f"{coeffs[key]['k']:g}" for key, _ in rows
          if key in coeffs and coeffs[key].get("U") is not None
          and coeffs[key].get("k") is not None}
    return ks.pop() if len(ks) == 1 else None


def table_rows(coeffs, rows):
    out = []
    for key, label in rows:
        e = coeffs.get(key)
        if e is None:
            continue
        v, u = round_to_U(e.get("value"), e.get("U"))
        k = e.get("k")
        iv = e.get("coverage_interval")
        interval = bool(e.get("U") is None and e.get("value") is not None and iv
                        and None not in iv)
        if interval:
            # asymmetric (chi-square) interval, U null: printed as the interval, never "± U"
            # (the digits as the conformity rows': half the width as the rounding step)
            a, b = float(iv[0]), float(iv[1])
            w = max(b - a, 1e-300) / 2
            v = round_to_U(e["value"], w)[0]
            u = f"[{round_to_U(a, w)[0]} … {round_to_U(b, w)[0]}]"
        out.append({"key": key, "label": label, "value": v, "U": u,
                    "unit": pretty_unit(e["unit"]),
                    "k": "" if k is None or u == "–" else f"{k:g}",
                    "reason": e.get("reason"), "interval": interval})
    return out


def temperature_plots(record, lettering="html"):
    """Certificate plots in the spirit of the paper's Fig. 3.

    1. bias k0 (mg) vs dT with the hinge fit, the tumble runs and the
       thermal-ramp hysteresis loop (heating and cooling legs), hT in the title;
    2. scale factor K1 (mA/g) vs dT with the hinge fit and the runs.

    The ramp is recorded in position 3 of mount OA, which reads
    k0(T) + deltaO(T) * g_local/g_n: the deltaO hinge model is subtracted so
    the loop sits on the k0 scale.  The base-plane errors' models are in the
    temperature-model table (and in results.json ``temperature_models``).

    ``lettering``: as :func:`accelcal.issuance.plots.svg_plot`; "html" (the certificate) returns
    :class:`accelcal.issuance.plots.Figure`, "svg" SVG text.
    """
    def _hinge_curve(h):
        """(x, y) of a hinge fit: its two segments through T0 (degC, unit of the fit)."""
        dT = np.asarray(h["dT_C"], dtype=float)
        xs = np.array([min(dT.min(), 0.0), 0.0, max(dT.max(), 0.0)])
        return xs, temperature.hinge_eval(xs, h["value_at_T0"], h["slope_above"],
                                          h["slope_below"])

    def _mount_points(h, scale, label_fmt="runs, mount {}"):
        """Run values of a hinge fit as point series, one per mount."""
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

    ``figs`` are :class:`accelcal.issuance.plots.Figure`: their SVG is served to the render from
    memory; ``labels`` is the HTML of their labels set as text over the images
    (:func:`accelcal.issuance.plots.row_html`, the images ``CERT_PLOT_WIDTH_PT`` wide and
    ``CERT_PLOT_GAP_PT`` apart, as the stylesheet draws them).
    """
    images = []
    for f in figs:
        name, data = cert_render.svg_asset(f.svg)
        images.append({"src": f"{cert_render.GENERATED}/{name}", "name": name, "data": data})
    return {"images": images,
            "labels": plots.row_html(figs, CERT_PLOT_WIDTH_PT, CERT_PLOT_GAP_PT)}


def pretty_unit(unit):
    """Display form of a results.json unit string: 'mA/g^2' -> 'mA/g²', 'degC' -> '°C'."""
    return (unit or "").replace("^2", "²").replace("^3", "³").replace("degC", "°C")


def run_rows(record):
    """Tumble runs for the certificate's conditions table (temperatures in degC).

    ``rms_ug`` is the rms residual of the run's least-squares fit in ug
    (mA divided by the run's K1).
    """
    def rms_ug(r):
        return float(r["lsq"]["rms_residual_mA"]) / float(r["lsq"]["coeffs"]["K1"]) * 1e6

    return [{"mount": r["mount"], "setpoint": r["setpoint_C"],
             "T": f"{r['temperature_C']:.2f}", "Tmin": f"{r['temp_min_C']:.2f}",
             "Tmax": f"{r['temp_max_C']:.2f}", "cycles": len(r["files"]),
             "strokes": int(r["Y_mA"].shape[0]), "rms_ug": f"{rms_ug(r):.1f}",
             **r["counts"]} for r in record.runs]


def stability_conditions(record):
    """Number, total duration (h) and temperature range (degC) of the stability launches."""
    L = record.launches_g
    if not L:
        return None
    hours = sum(float(np.asarray(t)[-1] - np.asarray(t)[0]) for t, _, _ in L) / 3600.0
    Tmin = min(float(np.min(T)) for _, _, T in L)
    Tmax = max(float(np.max(T)) for _, _, T in L)
    return {"n": len(L), "hours": f"{hours:.2f}", "Tmin": f"{Tmin:.2f}", "Tmax": f"{Tmax:.2f}"}


def limit_text(entry, cfg):
    """Human form of a conformity limit, e.g. '|k0| <= 0.005 g' or '1.2 <= K1 <= 1.5 mA/g'."""
    key, unit = entry["characteristic"], pretty_unit(entry.get("unit", ""))
    lim = next((x for x in cfg.get("limits", []) if x["characteristic"] == key), None)
    if lim is None:
        return f"{entry.get('limit')} {unit}".strip()
    # the same wording as conformity.requirement_text, typeset for print
    txt = conformity.requirement_text(lim, unit)
    for a, b in (("<=", "≤"), (">=", "≥"), (" .. ", " … "), ("degC", "°C")):
        txt = txt.replace(a, b)
    return txt


def interval_text(value, iv):
    """An asymmetric coverage interval printed as 'low … high' (the value's digits)."""
    a, b = float(iv[0]), float(iv[1])
    w = max(b - a, 1e-300)
    lo_s, _ = round_to_U(a, w / 2)
    hi_s, _ = round_to_U(b, w / 2)
    return f"{lo_s} … {hi_s}"


def conformity_rows(res, cfg):
    """Rows of the statement of conformity (value and U rounded together)."""
    rows = []
    for x in res.get("conformity", []):
        val = x.get("value")
        if isinstance(val, (list, tuple)):   # a span, e.g. the operating temperature range
            v = " … ".join("–" if a is None else f"{a:g}" for a in val) + " " + \
                pretty_unit(x.get("unit", ""))
            u = "–"
        elif val is None:
            v, u = "–", "–"
        elif x.get("U") is None and x.get("coverage_interval"):
            iv = x["coverage_interval"]
            v, _ = round_to_U(val, (iv[1] - iv[0]) / 2)
            u = "[" + interval_text(val, iv) + "]"
        else:
            v, u = round_to_U(val, x.get("U"))
        req = x.get("requirement")
        req = pretty_unit(req).replace("<=", "≤").replace(">=", "≥").replace(" .. ", " … ") \
            if req else limit_text(x, cfg)
        cond = pretty_unit(x.get("conditions") or "").replace("T0 = ", "T₀ = ")
        cond = cond.replace(f"at T₀ = {res['reference_temperature_C']:g} °C", "at T₀") \
            .replace("T0", "T₀")
        rows.append({"characteristic": x["characteristic"], "value": v, "U": u,
                     "limit": req + (f", {cond}" if cond else ""), "verdict": x["verdict"],
                     "reason": x.get("reason") if x["verdict"] == "not assessed" else None,
                     "note": x.get("note")})
    return rows


def k0_range_text(res):
    """'k0 over the tested range −39.8 … +80.2 °C: 0.95 … 5.84 mg' or None."""
    e = next((x for x in res.get("conformity", []) if x["characteristic"] == "k0"), None)
    r = (e or {}).get("over_tested_range")
    if not r:
        return None
    where = ("the k₀ limit is judged at every tested temperature, with U there"
             if e.get("applies") == "range" else "the k₀ limit applies at T₀")
    return (f"k₀ over the tested range {r['range_C'][0]:+.1f} … {r['range_C'][1]:+.1f} °C "
            f"(temperature model): {r['min_g'] * 1e3:.3f} … {r['max_g'] * 1e3:.3f} mg, "
            f"|k₀| at most {r['max_abs_g'] * 1e3:.3f} mg; {where}")


#: Flag codes in words for the certificate (results-format.md, additions after version 1).
FLAG_TITLES = {
    "temperature_drift": "Temperature drift during a run",
    "temperature_model_lack_of_fit": "Temperature model does not fit",
    "temperature_model_unchecked": "Temperature model not checked",
    "drift_extrapolated": "Drift extrapolated",
    "settling": "Readings still settling",
}


def flag_rows(res, max_rows=8):
    """Quality flags in words: [{title, text}], several of one code merged into one row."""
    by = {}
    for f in res.get("quality_flags", []):
        by.setdefault(f["code"], []).append(f)
    rows = []
    for code, fs in by.items():
        msgs = [(f"{f['file']}: " if f.get("file") and f["code"] == "settling" else "")
                + f["message"] for f in fs]
        tails = {m.split(" (", 1)[1] for m in msgs if " (" in m}
        if code == "temperature_drift" and len(msgs) > 1 and len(tails) == 1:
            # one run per flag: the common explanation once, after the runs
            msgs = [m.split(" (", 1)[0].replace("the chamber temperature drifted at ", "")
                    for m in msgs]
            msgs[-1] += " (" + tails.pop()
        if len(msgs) > max_rows:
            msgs = msgs[:max_rows] + [f"and {len(msgs) - max_rows} more (results.json "
                                      "quality_flags)"]
        title = FLAG_TITLES.get(code, code.replace("_", " ").capitalize())
        rows.append({"code": code, "title": title, "text": "; ".join(msgs)})
    return rows


def conventions(res):
    """Numbers for the 'Model and conventions' block: the K1 first-harmonic difference."""
    c = res["coefficients"]
    g = res["g_local_m_s2"] / 9.80665
    k3 = c.get("k3", {}).get("value")
    return {"harmonic_ppm": None if k3 is None else 0.75 * k3 * g * g * 1e6}


def overall_verdict(res):
    """The statement's verdict; without one: 'fail' if any characteristic fails, else
    'inconclusive' if any is, else 'pass'."""
    st = res.get("conformity_statement")
    if isinstance(st, dict) and st.get("verdict"):
        return st["verdict"]
    v = [x["verdict"] for x in res.get("conformity", [])]
    return "fail" if "fail" in v else "inconclusive" if "inconclusive" in v else "pass"


def headline(res):
    """'value ± U unit (k = 2)' strings of K1 and k0 for the summary box."""
    out = {}
    for key in ("K1", "k0"):
        e = res["coefficients"].get(key, {})
        v, u = round_to_U(e.get("value"), e.get("U"))
        out[key] = f"{v} {e.get('unit', '')}" if u == "–" else \
            f"({v} ± {u}) {e.get('unit', '')}, k = {e.get('k'):g}"
    return out


def certificate_context(res, record, meta, cfg, content_sha256=""):
    """Everything the certificate template needs (strings already formatted)."""
    from .register import content_sha256 as _csha

    c = res["coefficients"]
    verdicts = [x["verdict"] for x in res.get("conformity", [])]
    entry = next((s for s in meta["serials"] if s["serial"] == res["serial"]), {})
    nav = nav_block(res)
    return {
        "r": res, "meta": meta, "cfg": cfg, "lab": cfg["laboratory"],
        "issue_date": issue_date(meta, cfg),
        "sense_resistor_ohm": entry.get("sense_resistor_ohm", record.R_ohm),
        "coeff_rows": table_rows(c, COEFF_ROWS),
        "temp_rows": table_rows(c, TEMP_ROWS),
        "random_rows": table_rows(c, RANDOM_ROWS),
        "coeff_k": common_k(c, COEFF_ROWS), "temp_k": common_k(c, TEMP_ROWS),
        "random_k": common_k(c, RANDOM_ROWS),
        "temp_plots": plot_images(temperature_plots(record)),
        "stab_plots": plot_images(stability_plots(record)),
        "runs": run_rows(record),
        "stab_env": stability_conditions(record),
        "n_launches": len(record.launches_g),
        "notes": [str(n) for n in record.notes],
        "conformity_rows": conformity_rows(res, cfg),
        "conformity_counts": {"total": len(verdicts), "pass": verdicts.count("pass"),
                              "fail": verdicts.count("fail"),
                              "inconclusive": verdicts.count("inconclusive"),
                              "not_assessed": verdicts.count("not assessed")},
        "flags": flag_rows(res),
        "k0_range": k0_range_text(res),
        "conv": conventions(res),
        "drift": {"lag_s": cfg["ingest"].get("thermal_lag_s", 120.0),
                  "flag": cfg["ingest"].get("drift_flag_fraction_of_U", 1 / 3),
                  "reject": cfg["ingest"].get("drift_reject_fraction_of_U", 1.0)},
        "overall_verdict": overall_verdict(res),
        "headline": headline(res),
        "content_sha256": content_sha256 or _csha(res),
        "nav": nav_columns(nav),
        "budget": with_budget_tables(record.budget or {}, c),
    }


NAV_CHARS_PER_LINE = 60   # a column of the certificate's block holds 63 characters


def _nav_wrapped(line):
    """Printed rows of one line of the coefficient block (+ 1 where it wraps: breaks fall
    at spaces, not at the edge of the column)."""
    n = -(-len(line) // NAV_CHARS_PER_LINE)
    return 1 if n <= 1 else n + 1


def nav_rows(block):
    """Half of the printed rows of the coefficient block, rounded up.

    A line longer than a column (a long lot or serial name in the comment)
    counts as the rows it wraps to, so the last line (the CRC) is never
    pushed out of the box.
    """
    return -(-sum(_nav_wrapped(line) for line in block.splitlines()) // 2)


def nav_columns(block):
    """The coefficient block as two columns filled in order: ``left``, ``right``, ``rows``.

    The left column takes the first lines up to :func:`nav_rows` printed rows (at
    least one line), the right one the rest; ``rows`` (the box's height in lines) is
    the longer of the two.  A line is never split between the columns.  The
    certificate prints them as two blocks side by side (templates/certificate.css
    ``pre.nav``), which draws what CSS columns filled to that height drew
    (tests/test_certificate.py compares the pixels) at about a tenth of a
    certificate's PDF time: WeasyPrint lays multi-column content out column by
    column, more than once (docs/performance.md).
    """
    lines = block.splitlines()
    half = nav_rows(block)
    used, k = 0, 0
    while k < len(lines) and (k == 0 or used + _nav_wrapped(lines[k]) <= half):
        used += _nav_wrapped(lines[k])
        k += 1
    rest = sum(_nav_wrapped(line) for line in lines[k:])
    return {"left": "\n".join(lines[:k]), "right": "\n".join(lines[k:]),
            "rows": max(used, rest, 1)}


def nav_block(res):
    """Plain-text coefficient block for loading into the navigation system.

    One ``key = value  # unit`` line per coefficient (full double precision,
    ``null`` where not determined), comment lines naming the certificate, and
    a last line ``crc32 = XXXXXXXX`` over every preceding line joined with
    newlines (zlib CRC-32), so a loader can detect a transcription error.
    """
    import zlib

    c = res["coefficients"]
    lines = [f"# {res['certificate_id']}  {res['product']} s/n {res['serial']}  lot {res['lot']}",
             f"# T0 = {res['reference_temperature_C']} degC; accelerations in g_n = "
             "9.80665 m/s^2"]
    for k, e in c.items():
        v = "null" if e["value"] is None else repr(e["value"])
        lines.append(f"{k:<17}= {v:<24} # {e['unit']}")
    crc = zlib.crc32("\n".join(lines).encode()) & 0xFFFFFFFF
    lines.append(f"crc32            = {crc:08X}")
    return "\n".join(lines)


def certificate_pdf(res, record, meta, cfg, results_bytes, content_sha256=""):
    """PDF/A-3b bytes of the certificate, ``results_bytes`` embedded as results.json.

    The attachment is an associated file with relationship "Data"; it is
    omitted only when ``certificate.attach_results`` is false in the config.
    Every date inside the PDF is the issue date (byte-reproducible output).
    When results.json's ``signature`` says "signed", the PDF is then PAdES-signed
    (:func:`accelcal.issuance.cert_signing.sign_pdf`: an incremental update carrying the
    signing time, so signed output is not byte-reproducible).
    """
    ctx = certificate_context(res, record, meta, cfg, content_sha256)
    html = cert_render.render_certificate(ctx)
    att = []
    if cfg.get("certificate", {}).get("attach_results", True):
        att.append({"name": "results.json", "data": results_bytes, "relationship": "Data",
                    "description": f"machine-readable results of certificate "
                                   f"{res['certificate_id']} (results format "
                                   f"{res['format_version']})"})
    assets = {p["name"]: p["data"]
              for p in ctx["temp_plots"]["images"] + ctx["stab_plots"]["images"]}
    pdf = cert_render.html_to_pdf(html, attachments=att, date=ctx["issue_date"],
                                  assets=assets)
    if (res.get("signature") or {}).get("status") == cert_pdf.SIGNED:
        pdf = cert_signing.sign_pdf(pdf, cfg, reason=f"calibration certificate "
                                                    f"{res['certificate_id']} issued")
    return pdf


SUMMARY_DISTS = (("K1", "scale factor K1", "mA/g", 1.0), ("k0", "bias k0", "mg", 1e3),
                 ("betaT1", "betaT1 (dT > 0)", "ppm/degC", 1.0),
                 ("betaT2", "betaT2 (dT < 0)", "ppm/degC", 1.0))
