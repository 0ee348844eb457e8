"""Certificate and lot-summary contexts (tables, plots) for the templates."""
from __future__ import annotations

import numpy as np

from ..science import hysteresis_steps
from ..uncertainty import conformity
from . import cert_pdf, cert_plots, cert_render, cert_signing, nav_block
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
    """Issue date: configured, else the test date (never the wall clock).

    Parameters
    ----------
    meta : dict
        Validated lot.yaml (``test_date``).
    cfg : dict
        Configuration.

    Returns
    -------
    str
        ISO date.
    """
    return cfg.get("certificate", {}).get("issue_date") or meta["test_date"]


def common_k(coeffs, rows):
    """The coverage factor shared by every row with a U (as printed), else None.

    Parameters
    ----------
    coeffs : dict
        results.json ``coefficients``.
    rows : list of (str, str)
        (key, label) of the table.

    Returns
    -------
    float or None
        The shared k.
    """
    ks = {f"{coeffs[key]['k']:g}" for key, _ in rows
          if key in coeffs and coeffs[key].get("U") is not None
          and coeffs[key].get("k") is not None}
    return ks.pop() if len(ks) == 1 else None


def table_rows(coeffs, rows):
    """Rows of a coefficient table of the certificate: value and U rounded together.

    Parameters
    ----------
    coeffs : dict
        results.json ``coefficients``.
    rows : list of (str, str)
        (key, label) of the table, in order.

    Returns
    -------
    list of dict
        ``key``, ``label``, ``value``, ``U`` (or the asymmetric interval), ``unit``,
        ``k``, ``reason``, ``interval`` per coefficient present.
    """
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


def pretty_unit(unit):
    """Display form of a results.json unit string: 'mA/g^2' -> 'mA/g²', 'degC' -> '°C'.

    Parameters
    ----------
    unit : str or None
        A results.json unit.

    Returns
    -------
    str
        The printed unit.
    """
    return (unit or "").replace("^2", "²").replace("^3", "³").replace("degC", "°C")


def run_rows(record):
    """Tumble runs for the certificate's conditions table (temperatures in degC).

    ``rms_ug`` is the rms residual of the run's least-squares fit in ug
    (mA divided by the run's K1).

    Returns
    -------
    list of dict
        One row a run (mount, setpoint degC, temperature degC, rms residual ug, strokes).

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The evaluated record.
    """
    def rms_ug(r):
        return float(r["lsq"]["rms_residual_mA"]) / float(r["lsq"]["coeffs"]["K1"]) * 1e6

    return [{"mount": r["mount"], "setpoint": r["setpoint_C"],
             "T": f"{r['temperature_C']:.2f}", "Tmin": f"{r['temp_min_C']:.2f}",
             "Tmax": f"{r['temp_max_C']:.2f}", "cycles": len(r["files"]),
             "strokes": int(r["Y_mA"].shape[0]), "rms_ug": f"{rms_ug(r):.1f}",
             **r["counts"]} for r in record.runs]


def stability_conditions(record):
    """Number, total duration (h) and temperature range (degC) of the stability launches.

    Parameters
    ----------
    record : accelcal.science.record.SerialRecord
        The evaluated record.

    Returns
    -------
    dict or None
        ``n``, ``hours``, ``Tmin``, ``Tmax`` (strings), or None without launches.
    """
    L = record.launches_g
    if not L:
        return None
    hours = sum(float(np.asarray(t)[-1] - np.asarray(t)[0]) for t, _, _ in L) / 3600.0
    Tmin = min(float(np.min(T)) for _, _, T in L)
    Tmax = max(float(np.max(T)) for _, _, T in L)
    return {"n": len(L), "hours": f"{hours:.2f}", "Tmin": f"{Tmin:.2f}", "Tmax": f"{Tmax:.2f}"}


def limit_text(entry, cfg):
    """Human form of a conformity limit, e.g. '|k0| <= 0.005 g' or '1.2 <= K1 <= 1.5 mA/g'.

    Parameters
    ----------
    entry : dict
        A results.json ``conformity`` entry.
    cfg : dict
        Configuration.

    Returns
    -------
    str
        The printed limit.
    """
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
    """An asymmetric coverage interval printed as 'low … high' (the value's digits).

    Parameters
    ----------
    value : float
        The value, in the interval's unit.
    iv : sequence of float
        [low, high].

    Returns
    -------
    str
        The printed interval.
    """
    a, b = float(iv[0]), float(iv[1])
    w = max(b - a, 1e-300)
    lo_s, _ = round_to_U(a, w / 2)
    hi_s, _ = round_to_U(b, w / 2)
    return f"{lo_s} … {hi_s}"


def conformity_rows(res, cfg):
    """Rows of the statement of conformity (value and U rounded together).

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).
    cfg : dict
        Configuration.

    Returns
    -------
    list of dict
        Rows (strings) of the conformity table.
    """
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
    """'k0 over the tested range −39.8 … +80.2 °C: 0.95 … 5.84 mg' or None.

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).

    Returns
    -------
    str or None
        The printed k0 range (mg over degC).
    """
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
    "stand_limit_assumed": "Stand calibration not stated (limit assumed)",
}


def flag_rows(res, max_rows=8):
    """Quality flags in words: [{title, text}], several of one code merged into one row.

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).
    max_rows : int
        Most rows printed (then a count of the rest).

    Returns
    -------
    list of dict
        ``{title, text}`` rows.
    """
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
    """Numbers for the 'Model and conventions' block: the K1 first-harmonic difference.

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).

    Returns
    -------
    dict
        ``harmonic_ppm``: 0.75 k3 gamma^2, ppm (None without k3).
    """
    c = res["coefficients"]
    g = res["g_local_m_s2"] / 9.80665
    k3 = c.get("k3", {}).get("value")
    return {"harmonic_ppm": None if k3 is None else 0.75 * k3 * g * g * 1e6}


def overall_verdict(res):
    """The statement's verdict; without one: 'fail' if any characteristic fails, else
    'inconclusive' if any is, else 'pass'.

    Returns
    -------
    str
        "pass", "partial", "inconclusive" or "fail".

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).
    """
    st = res.get("conformity_statement")
    if isinstance(st, dict) and st.get("verdict"):
        return st["verdict"]
    v = [x["verdict"] for x in res.get("conformity", [])]
    return "fail" if "fail" in v else "inconclusive" if "inconclusive" in v else "pass"


def headline(res):
    """'value ± U unit (k = 2)' strings of K1 and k0 for the summary box.

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).

    Returns
    -------
    dict
        {"K1", "k0"}: the printed strings.
    """
    out = {}
    for key in ("K1", "k0"):
        e = res["coefficients"].get(key, {})
        v, u = round_to_U(e.get("value"), e.get("U"))
        out[key] = f"{v} {e.get('unit', '')}" if u == "–" else \
            f"({v} ± {u}) {e.get('unit', '')}, k = {e.get('k'):g}"
    return out


def certificate_context(res, record, meta, cfg, content_sha256=""):
    """Everything the certificate template needs (strings already formatted).

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).
    record : accelcal.science.record.SerialRecord
        The evaluated record.
    meta : dict
        Validated lot.yaml.
    cfg : dict
        Configuration.
    content_sha256 : str
        The statement's hash (register), printed on the certificate.

    Returns
    -------
    dict
        The template's context.
    """
    from .register import content_sha256 as _csha

    c = res["coefficients"]
    verdicts = [x["verdict"] for x in res.get("conformity", [])]
    entry = next((s for s in meta["serials"] if s["serial"] == res["serial"]), {})
    nav = nav_block.nav_block(res)
    return {
        "r": res, "meta": meta, "cfg": cfg, "lab": cfg["laboratory"],
        "issue_date": issue_date(meta, cfg),
        "sense_resistor_ohm": entry.get("sense_resistor_ohm", record.R_ohm),
        "coeff_rows": table_rows(c, COEFF_ROWS),
        "temp_rows": table_rows(c, TEMP_ROWS),
        "random_rows": table_rows(c, RANDOM_ROWS),
        "coeff_k": common_k(c, COEFF_ROWS), "temp_k": common_k(c, TEMP_ROWS),
        "random_k": common_k(c, RANDOM_ROWS),
        "temp_plots": cert_plots.plot_images(cert_plots.temperature_plots(record)),
        "stab_plots": cert_plots.plot_images(cert_plots.stability_plots(record)),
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
        "thermal": hysteresis_steps.certificate_rows(res),   # issue 23: branches of the runs
        "k0_range": k0_range_text(res),
        "conv": conventions(res),
        "drift": {"lag_s": cfg["ingest"].get("thermal_lag_s", 120.0),
                  "flag": cfg["ingest"].get("drift_flag_fraction_of_U", 1 / 3),
                  "reject": cfg["ingest"].get("drift_reject_fraction_of_U", 1.0)},
        "overall_verdict": overall_verdict(res),
        "headline": headline(res),
        "content_sha256": content_sha256 or _csha(res),
        "nav": nav_block.nav_columns(nav),
        "budget": with_budget_tables(record.budget or {}, c),
        "navsys": navigation_section(res),
    }


def navigation_section(res):
    """Context of "For the navigation system" with its plot as a certificate image row.

    Parameters
    ----------
    res : dict
        results.json.

    Returns
    -------
    dict or None
        :func:`accelcal.issuance.navigation.context` with ``plot``
        (:func:`accelcal.issuance.cert_plots.plot_images`); None without a compensation block.
    """
    from . import navigation

    ns = navigation.context(res)
    return None if ns is None else {**ns, "plot": cert_plots.plot_images([ns["figure"]])}


def certificate_pdf(res, record, meta, cfg, results_bytes, content_sha256="", dcc_bytes=None):
    """PDF/A-3b bytes of the certificate, ``results_bytes`` embedded as results.json.

    The attachment is an associated file with relationship "Data"; it is
    omitted only when ``certificate.attach_results`` is false in the config.
    ``dcc_bytes`` (the DCC, :func:`accelcal.issuance.dcc.build`) is embedded as
    certificate.dcc.xml, relationship "Alternative"
    (:func:`accelcal.issuance.cert_render.dcc_attachment`), before the signature.
    Every date inside the PDF is the issue date (byte-reproducible output).
    When results.json's ``signature`` says "signed", the PDF is then PAdES-signed
    (:func:`accelcal.issuance.cert_signing.sign_pdf`: an incremental update carrying the
    signing time, so signed output is not byte-reproducible).

    Returns
    -------
    bytes
        The PDF (signed when a key is configured).

    Parameters
    ----------
    res : dict
        The certificate's results.json (statement with ids).
    record : accelcal.science.record.SerialRecord
        The evaluated record.
    meta : dict
        Validated lot.yaml.
    cfg : dict
        Configuration.
    results_bytes : bytes
        The results.json written next to it (embedded).
    content_sha256 : str
        The statement's hash.
    """
    ctx = certificate_context(res, record, meta, cfg, content_sha256)
    html = cert_render.render_certificate(ctx)
    att = []
    if cfg.get("certificate", {}).get("attach_results", True):
        att.append({"name": "results.json", "data": results_bytes, "relationship": "Data",
                    "description": f"machine-readable results of certificate "
                                   f"{res['certificate_id']} (results format "
                                   f"{res['format_version']})"})
    if dcc_bytes is not None:
        att.append(cert_render.dcc_attachment(dcc_bytes, res["certificate_id"]))
    assets = {p["name"]: p["data"]
              for p in ctx["temp_plots"]["images"] + ctx["stab_plots"]["images"]
              + (ctx["navsys"]["plot"]["images"] if ctx["navsys"] else [])}
    pdf = cert_render.html_to_pdf(html, attachments=att, date=ctx["issue_date"],
                                  assets=assets)
    if (res.get("signature") or {}).get("status") == cert_pdf.SIGNED:
        pdf = cert_signing.sign_pdf(pdf, cfg, reason=f"calibration certificate "
                                                    f"{res['certificate_id']} issued")
    return pdf


SUMMARY_DISTS = (("K1", "scale factor K1", "mA/g", 1.0), ("k0", "bias k0", "mg", 1e3),
                 ("betaT1", "betaT1 (dT > 0)", "ppm/degC", 1.0),
                 ("betaT2", "betaT2 (dT < 0)", "ppm/degC", 1.0))
