"""Trends across lots: statistical process control of the per-lot statistics.

Pure functions: per-lot summaries (``lot-summary.csv`` rows) in, ``trends.csv``
rows, control-chart points and the ``trends.html`` text out.  No Snakemake.

Method (docs/trends.md)
-----------------------
* One point per lot and statistic: mean and standard deviation over the lot's
  certified serials of K1 (mA/g), k0 (g), betaT1 (ppm/degC) and k0L (g).
* Lots in test-date order (ties: lot name).  The centre line and the limits of
  lot *i* come from the lots before it (at most ``baseline_lots`` of them, the
  most recent; lots a rule 1 fired on are left out of later baselines), and only
  once ``min_baseline_lots`` are there: ``c`` = mean, ``s`` = standard deviation
  (ddof 1) of those lots' values, i.e. the spread of the other lots' means.
* With ``k`` baseline lots, ``t = (x - c) / (s * sqrt(1 + 1/k))`` is Student-t
  with ``k - 1`` degrees of freedom for a lot of the same process (prediction
  interval).  It is mapped to the normal score with the same tail probability,
  ``z = Phi^-1(F_t(t))``, so the 1/2/3-sigma zones keep their usual false-alarm
  rates however few lots the baseline has.  The charts draw the limits in the
  statistic's unit: ``c ± q_j * s * sqrt(1 + 1/k)``, ``q_j = F_t^-1(Phi(j))``.
* Western Electric rules on ``z`` (a point without limits is not judged and
  breaks runs); a rule fires on the lot that completes its pattern:

  ``WE1`` one point beyond 3 sigma; ``WE2`` two of three consecutive points beyond
  2 sigma on the same side; ``WE3`` four of five consecutive points beyond
  1 sigma on the same side; ``WE4`` eight consecutive points on the same side of
  the centre line.
"""
from __future__ import annotations

import csv
import functools
import io
import math
from pathlib import Path

import numpy as np

#: (key in lot-summary.csv, name, unit as in the project's column names, display unit)
COEFFS = (("K1_mA_per_g", "K1", "mA_per_g", "mA/g"),
          ("k0_g", "k0", "g", "g"),
          ("betaT1_ppm_per_degC", "betaT1", "ppm_per_degC", "ppm/°C"),
          ("k0L_g", "k0L", "g", "g"))
RULE_TEXT = {"WE1": "one point beyond 3σ",
             "WE2": "2 of 3 consecutive points beyond 2σ, same side",
             "WE3": "4 of 5 consecutive points beyond 1σ, same side",
             "WE4": "8 consecutive points on one side of the centre line"}
DEFAULTS = {"min_baseline_lots": 5, "baseline_lots": 25}


def columns():
    """Column names of trends.csv (units in the names, as lot-summary.csv)."""
    cols = ["lot", "test_date", "serials_listed", "serials_accepted", "serials_pass",
            "yield_pct"]
    for _, name, unit, _ in COEFFS:
        cols += [f"{name}_mean_{unit}", f"{name}_sd_{unit}"]
    return cols + ["flags"]


def series_names():
    """The charted statistics, e.g. ``K1_mean_mA_per_g`` (also trends.csv columns)."""
    return [c for c in columns() if "_mean_" in c or "_sd_" in c]


# --- per-lot statistics --------------------------------------------------------------------

def parse_lot_summary(text):
    """Rows of a lot-summary.csv text as dicts."""
    return list(csv.DictReader(io.StringIO(text)))


def _num(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def lot_statistics(lot, test_date, rows):
    """One trends.csv row (without ``flags``) from the rows of a lot's lot-summary.csv.

    Parameters
    ----------
    lot : str
    test_date : str
        ISO date of the lot (lot.yaml), '' when unknown (lot not processed).
    rows : list of dict
        lot-summary.csv rows; a lot whose lot.yaml could not be used has the one
        row ``(whole lot)``: it counts no serial and has no statistics.

    Returns
    -------
    dict
        Counts, ``yield_pct`` = serials passing every limit / serials listed × 100
        (the lot summary's yield), mean and standard deviation (ddof 1; None with
        fewer than 2 values) of each coefficient over the certified serials.
    """
    rows = [r for r in rows if r.get("serial") != "(whole lot)"]
    acc = [r for r in rows if r.get("status") == "accepted"]
    n_pass = sum(r.get("verdict") == "pass" for r in acc)
    out = {"lot": lot, "test_date": test_date or "", "serials_listed": len(rows),
           "serials_accepted": len(acc), "serials_pass": n_pass,
           "yield_pct": 100.0 * n_pass / len(rows) if rows else None}
    for key, name, unit, _ in COEFFS:
        v = np.array([x for x in (_num(r.get(key)) for r in acc) if x is not None])
        out[f"{name}_mean_{unit}"] = float(v.mean()) if v.size else None
        out[f"{name}_sd_{unit}"] = float(v.std(ddof=1)) if v.size > 1 else None
    return out


def order_lots(stats):
    """Lots in test-date order (ties and unknown dates: by name; unknown dates last)."""
    return sorted(stats, key=lambda s: (s["test_date"] == "", s["test_date"], s["lot"]))


# --- control charts ------------------------------------------------------------------------

def _t_to_z(t, df):
    """Normal score with the tail probability of Student-t ``t`` (``df`` degrees)."""
    from scipy import stats

    if not math.isfinite(t):
        return t
    # from the smaller tail, so large |t| keeps its precision
    p = stats.t.sf(abs(t), df)
    return math.copysign(float(stats.norm.isf(p)), t)


@functools.lru_cache(maxsize=1024)
def _z_quantile(j, df):
    """t value whose tail probability is that of ``j`` standard normal deviations."""
    from scipy import stats

    return float(stats.t.isf(stats.norm.sf(j), df))


def control_chart(values, min_baseline=DEFAULTS["min_baseline_lots"],
                  baseline=DEFAULTS["baseline_lots"]):
    """Centre line, limits, zone score and Western Electric rules of one series.

    Parameters
    ----------
    values : list of float or None
        The statistic of each lot, in test-date order (None: not available; such a
        lot is not judged and breaks runs).
    min_baseline : int
        Lots a baseline needs before limits are drawn (>= 2).
    baseline : int
        At most this many preceding lots (the most recent) form the baseline.

    Returns
    -------
    list of dict
        Per lot: ``value``, ``centre``, ``limits`` (``{1: (lo, hi), 2: ..., 3: ...}``
        or None), ``z`` (normal-equivalent score or None), ``n_baseline``,
        ``rules`` (list of the rule names that fired on this lot).
    """
    min_baseline = max(2, int(min_baseline))
    pts, base = [], []          # base: indices usable as baseline for later lots
    for i, x in enumerate(values):
        x = None if x is None or not math.isfinite(x) else float(x)
        p = {"value": x, "centre": None, "limits": None, "z": None, "n_baseline": 0,
             "rules": []}
        b = [values[j] for j in base[-baseline:]]
        if x is not None and len(b) >= min_baseline:
            k = len(b)
            c, s = float(np.mean(b)), float(np.std(b, ddof=1))
            scale = s * math.sqrt(1 + 1 / k)
            p["centre"], p["n_baseline"] = c, k
            p["limits"] = {j: (c - _z_quantile(j, k - 1) * scale,
                               c + _z_quantile(j, k - 1) * scale) for j in (1, 2, 3)}
            if scale > 0:
                p["z"] = _t_to_z((x - c) / scale, k - 1)
            else:   # every baseline lot identical: any difference is outside
                p["z"] = 0.0 if x == c else math.copysign(math.inf, x - c)
        pts.append(p)
        p["rules"] = _rules_at(pts, i)
        if x is not None and "WE1" not in p["rules"]:
            base.append(i)
    return pts


def _rules_at(pts, i):
    """Western Electric rules that fire at point ``i`` (it completes the pattern)."""
    z = pts[i]["z"]
    if z is None:
        return []
    fired = []
    side = 1 if z > 0 else -1 if z < 0 else 0

    def window(n):
        w = [p["z"] for p in pts[max(0, i - n + 1): i + 1]]
        return w if len(w) == n and all(v is not None for v in w) else None

    if abs(z) > 3:
        fired.append("WE1")
    for rule, n, m, lim in (("WE2", 3, 2, 2.0), ("WE3", 5, 4, 1.0)):
        w = window(n)
        if side and abs(z) > lim and w is not None and \
                sum(v * side > lim for v in w) >= m:
            fired.append(rule)
    w = window(8)
    if side and w is not None and all(v * side > 0 for v in w):
        fired.append("WE4")
    return fired


def trends(stats, settings=None):
    """trends.csv rows (lots in test-date order) and the chart of every series.

    Parameters
    ----------
    stats : list of dict
        :func:`lot_statistics` of every lot.
    settings : dict, optional
        ``min_baseline_lots``, ``baseline_lots`` (config ``trends``).

    Returns
    -------
    rows : list of dict
        ``stats`` in test-date order, each with ``flags``: the rules that fired
        on that lot as ``RULE:series`` joined by ``"; "`` (e.g.
        ``WE1:K1_mean_mA_per_g``), '' when none.
    charts : dict
        series name -> :func:`control_chart` points (same order as ``rows``).
    """
    st = {**DEFAULTS, **(settings or {})}
    rows = [dict(r) for r in order_lots(stats)]
    charts = {}
    for name in series_names():
        charts[name] = control_chart([r.get(name) for r in rows], st["min_baseline_lots"],
                                     st["baseline_lots"])
    for i, r in enumerate(rows):
        r["flags"] = "; ".join(f"{rule}:{name}" for name in series_names()
                               for rule in charts[name][i]["rules"])
    return rows, charts


def csv_text(rows):
    """trends.csv: one row per lot, full precision (repr), '' for not available."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = columns()
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float)
                                                 else r[c]) for c in cols])
    return buf.getvalue()


# --- trends.html ---------------------------------------------------------------------------

def _fmt(v, digits=5):
    if v is None:
        return "–"
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e5:
        return f"{v:.{digits}g}"
    return f"{v:.{max(1, digits - 2)}e}"


def chart_svg(rows, pts, title, ylabel, floor=None):
    """SVG control chart: values, centre line, 1/2/3-sigma limits, flagged lots marked.

    ``floor``: limits below it are drawn at it (0 for a standard deviation, which
    cannot be negative; the rules are judged on the unclipped limits).

    Lots on the x axis in test-date order (labelled with the lot name), the
    statistic with its unit on the y axis, a legend below.  Width follows the
    page (``viewBox``, CSS ``width: 100%``).
    """
    from html import escape

    from .plots import COLORS, FONT, nice_ticks

    W, H, L, R, T, B = 640, 300, 78, 14, 26, 78
    pw, ph = W - L - R, H - T - B
    n = len(rows)
    def clip(v):
        return v if floor is None or v is None else max(v, floor)

    ys = [p["value"] for p in pts if p["value"] is not None]
    for p in pts:
        if p["limits"]:
            ys += [clip(p["limits"][3][0]), p["limits"][3][1]]
    ys = [y for y in ys if math.isfinite(y)]
    legend = [("lot value", COLORS[0], "point"), ("centre line (lots before)", "#333", "line"),
              ("±1σ, ±2σ limits", "#7a9cc6", "dash"), ("±3σ limits", COLORS[1], "line"),
              ("rule fired (WE1–WE4)", COLORS[1], "ring")]
    Hl = H + 16 * ((len(legend) + 1) // 2) + 6
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {Hl}" '
           f'font-family="{FONT}" class="chart" role="img" aria-label="{escape(title)}">',
           f'<text x="{L}" y="16" font-size="13" font-weight="bold">{escape(title)}</text>']
    if not ys:
        out.append(f'<text x="{L}" y="{T + ph / 2}" font-size="12">no values</text></svg>')
        return "".join(out)
    lo, hi = min(ys), max(ys)
    pad = (hi - lo) * 0.08 or abs(lo) * 1e-3 or 1e-9
    lo_ax = lo - pad if floor is None else max(floor, lo - pad)
    ticks = nice_ticks(lo_ax, hi + pad, 5)
    if floor is not None:
        ticks = [t for t in ticks if t >= floor]
    y0, y1 = min(ticks[0], lo_ax), max(ticks[-1], hi + pad)

    def px(i):
        return L + (i + 0.5) / max(n, 1) * pw

    def py(v):
        return T + ph - (v - y0) / (y1 - y0) * ph

    out.append(f'<rect x="{L}" y="{T}" width="{pw}" height="{ph}" fill="none" '
               f'stroke="#888" stroke-width="0.8"/>')
    grid = "".join(f"M{L},{py(v):.1f}H{L + pw}" for v in ticks if y0 <= v <= y1)
    out.append(f'<path d="{grid}" stroke="#e3e3e3" stroke-width="0.8"/>')
    for v in ticks:
        if y0 <= v <= y1:
            out.append(f'<text x="{L - 5}" y="{py(v) + 4:.1f}" text-anchor="end" '
                       f'font-size="11" fill="#333">{_fmt(v, 4)}</text>')
    step = max(1, math.ceil(n / 24))       # at most ~24 lot labels
    for i, r in enumerate(rows):
        if i % step == 0:
            X = px(i)
            out.append(f'<text x="{X:.1f}" y="{T + ph + 12}" font-size="10" fill="#333" '
                       f'text-anchor="end" transform="rotate(-40 {X:.1f} {T + ph + 12})">'
                       f'{escape(r["lot"])}</text>')
    out.append(f'<text x="{L + pw / 2}" y="{H - 6}" text-anchor="middle" font-size="11">'
               f'lot, in test-date order</text>')
    out.append(f'<text x="14" y="{T + ph / 2}" text-anchor="middle" font-size="11" '
               f'transform="rotate(-90 14 {T + ph / 2})">{escape(ylabel)}</text>')

    def steps(get):
        d, pen = [], False
        for i, p in enumerate(pts):
            v = get(p)
            if v is None or not math.isfinite(v):
                pen = False
                continue
            a, b = L + i / n * pw, L + (i + 1) / n * pw
            d.append(f"{'L' if pen else 'M'}{a:.1f},{py(v):.1f}H{b:.1f}")
            pen = True
        return "".join(d)

    for j, color, dash in ((1, "#7a9cc6", "4,3"), (2, "#7a9cc6", "4,3"), (3, COLORS[1], "")):
        for side in (0, 1):
            d = steps(lambda p, j=j, side=side: clip(p["limits"][j][side]) if p["limits"]
                      else None)
            if d:
                out.append(f'<path d="{d}" fill="none" stroke="{color}" stroke-width="1"'
                           + (f' stroke-dasharray="{dash}"' if dash else "") + "/>")
    d = steps(lambda p: p["centre"])
    if d:
        out.append(f'<path d="{d}" fill="none" stroke="#333" stroke-width="1.2"/>')
    line = "".join(f"{'M' if i == 0 or pts[i - 1]['value'] is None else 'L'}"
                   f"{px(i):.1f},{py(p['value']):.1f}"
                   for i, p in enumerate(pts) if p["value"] is not None)
    out.append(f'<path d="{line}" fill="none" stroke="{COLORS[0]}" stroke-width="1.2"/>')
    for i, p in enumerate(pts):
        if p["value"] is None:
            continue
        X, Y = px(i), py(p["value"])
        tip = f'{rows[i]["lot"]} ({rows[i]["test_date"]}): {_fmt(p["value"], 7)}'
        if p["rules"]:
            tip += " — " + ", ".join(p["rules"])
            out.append(f'<circle cx="{X:.1f}" cy="{Y:.1f}" r="7" fill="none" '
                       f'stroke="{COLORS[1]}" stroke-width="2"/>')
            out.append(f'<text x="{X:.1f}" y="{max(Y - 10, T + 10):.1f}" text-anchor="middle" '
                       f'font-size="10" font-weight="bold" fill="{COLORS[1]}" '
                       f'class="rule">{",".join(p["rules"])}</text>')
        out.append(f'<circle cx="{X:.1f}" cy="{Y:.1f}" r="3.2" fill="{COLORS[0]}">'
                   f'<title>{escape(tip)}</title></circle>')
    for k, (lab, color, kind) in enumerate(legend):
        X, Y = L + (k % 2) * (pw / 2), H + 12 + 16 * (k // 2)
        if kind == "point":
            out.append(f'<circle cx="{X + 9}" cy="{Y - 4}" r="3.2" fill="{color}"/>')
        elif kind == "ring":
            out.append(f'<circle cx="{X + 9}" cy="{Y - 4}" r="6" fill="none" stroke="{color}" '
                       f'stroke-width="2"/>')
        else:
            out.append(f'<path d="M{X},{Y - 4}h18" stroke="{color}" stroke-width="1.2"'
                       + (' stroke-dasharray="4,3"' if kind == "dash" else "") + "/>")
        out.append(f'<text x="{X + 24}" y="{Y}" font-size="11" class="legend">'
                   f'{escape(lab)}</text>')
    out.append("</svg>")
    return "".join(out)


def html_text(rows, charts, settings=None, lab=None):
    """trends.html (self-contained: inline CSS and SVG, links to each lot's summary)."""
    from . import cert_render

    st = {**DEFAULTS, **(settings or {})}
    figs = []
    for _, name, unit, disp in COEFFS:
        for stat, label in (("mean", "mean"), ("sd", "standard deviation")):
            key = f"{name}_{stat}_{unit}"
            figs.append({"key": key, "svg": chart_svg(
                rows, charts[key], f"{name}: lot {label}", f"{name} {label}, {disp}",
                floor=0.0 if stat == "sd" else None)})
    flagged = [r for r in rows if r["flags"]]
    return cert_render.env().get_template("trends.html.j2").render(
        rows=rows, figs=figs, flagged=flagged, settings=st, rule_text=RULE_TEXT,
        coeffs=COEFFS, lab=lab or {}, fmt=_fmt)


def write_trends(summaries, test_dates, out_csv, out_html, settings=None, lab=None, *, write):
    """Read every lot's lot-summary.csv and write trends.csv and trends.html.

    Parameters
    ----------
    summaries : list of path
        ``<results>/<lot>/lot-summary.csv``; the lot is the folder name.
    test_dates : dict
        lot -> ISO test date (from lot.yaml; '' when it could not be read).
    out_csv, out_html : path
        trends.csv and trends.html.
    settings : dict, optional
        The ``trends`` configuration (control-chart limits).
    lab : dict, optional
        The ``laboratory`` configuration (page heading).
    write : callable
        ``write(path, bytes)``: the issue job's atomic write
        (:func:`accelcal.run.job_files.atomic_write`; keyword only).

    Returns
    -------
    list of dict
        The rows of trends.csv, one a lot.
    """
    stats = [lot_statistics(Path(p).parent.name, str(test_dates.get(Path(p).parent.name) or ""),
                            parse_lot_summary(Path(p).read_text())) for p in summaries]
    rows, charts = trends(stats, settings)
    write(out_csv, csv_text(rows).encode())
    write(out_html, html_text(rows, charts, settings, lab).encode())
    return rows
