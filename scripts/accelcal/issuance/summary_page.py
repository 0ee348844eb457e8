"""The lot summary page (lot-summary.html): histograms, lot statistics, the HTML.
"""
from __future__ import annotations

import numpy as np

from . import cert_render, plots
from .report import SUMMARY_DISTS


def histogram_svg(values, label, unit):
    """Step histogram of one coefficient across the lot (SVG)."""
    v = np.asarray(values, dtype=float)
    nb = int(np.clip(np.ceil(np.sqrt(v.size)), 3, 30))
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        span = abs(lo) * 1e-6 or 1e-9
        lo, hi = lo - span, hi + span
    counts, edges = np.histogram(v, bins=nb, range=(lo, hi))
    x = np.repeat(edges, 2)
    y = np.concatenate([[0], np.repeat(counts, 2), [0]]).astype(float)
    return plots.svg_plot([{"x": x, "y": y, "style": "line", "label": f"{v.size} serials"},
                           {"x": v, "y": np.zeros_like(v), "style": "points"}],
                          f"{label}, {unit}", "serials", f"distribution of {label}",
                          width=340, height=210, ymin=0.0)


def lot_statistics(rows):
    """Mean, standard deviation, min and max of the key coefficients over accepted serials."""
    acc = [r for r in rows if r["status"] == "accepted"]
    out = []
    for key, label, unit, scale in SUMMARY_DISTS:
        vals = np.asarray([r["key"][key] for r in acc if r.get("key", {}).get(key) is not None],
                          dtype=float) * scale
        if vals.size == 0:
            continue
        out.append({"key": key, "label": label, "unit": unit, "n": int(vals.size),
                    "mean": f"{vals.mean():.6g}",
                    "sd": f"{vals.std(ddof=1):.3g}" if vals.size > 1 else "–",
                    "min": f"{vals.min():.6g}", "max": f"{vals.max():.6g}", "values": vals})
    return out


def summary_html(ctx, cfg):
    """HTML of the lot summary: table of serials, distributions, rejected serials."""
    rows = ctx["rows"]
    acc = [r for r in rows if r["status"] == "accepted"]
    stats = lot_statistics(rows)
    figs = [histogram_svg(s["values"], s["label"], s["unit"]) for s in stats]
    verdicts = [r.get("verdict") for r in acc]
    flag_counts = {}
    for r in acc:
        for code in dict.fromkeys(r.get("flags") or []):
            flag_counts[code] = flag_counts.get(code, 0) + 1
    ctx = {**ctx, "figs": figs, "stats": stats, "n_total": len(rows), "n_accepted": len(acc),
           "n_pass": verdicts.count("pass"), "n_fail": verdicts.count("fail"),
           "n_inconclusive": verdicts.count("inconclusive"),
           "n_partial": verdicts.count("partial"),
           "flag_counts": sorted(flag_counts.items()),
           "n_rejected": len(rows) - len(acc),
           "yield_pct": (100.0 * verdicts.count("pass") / len(rows)) if rows else 0.0,
           "lab": cfg.get("laboratory", {})}
    ctx.setdefault("meta", None)
    ctx.setdefault("keys", [])
    ctx.setdefault("units", {})
    return cert_render.render_summary(ctx)
