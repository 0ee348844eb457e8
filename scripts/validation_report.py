"""The validation study's report (``scripts/validation_study.py``): tables and the
per-cell judgement of the coverage target (issue 23 item 7)."""
from __future__ import annotations

UNITS = {"K0": ("µA", 1e3), "K1": ("ppm", "rel"), "K2": ("nA", 1e6), "K3": ("nA", 1e6),
         "MO": ("nA/g", 1e6), "MP": ("nA/g", 1e6), "MiP": ("nA", 1e6), "k0": ("µg", 1e6),
         "k2": ("µg/g²", 1e6), "k3": ("µg/g³", 1e6), "deltaO": ("µrad", 1e6),
         "deltaP": ("µrad", 1e6), "deltaIP": ("µg/g²", 1e6), "lambdaT1": ("µg/°C", 1e6),
         "lambdaT2": ("µg/°C", 1e6), "betaT1": ("ppm/°C", 1), "betaT2": ("ppm/°C", 1),
         "gammaOT1": ("µrad/°C", 1e6), "gammaOT2": ("µrad/°C", 1e6),
         "gammaPT1": ("µrad/°C", 1e6), "gammaPT2": ("µrad/°C", 1e6), "k0L": ("µg", 1e6),
         "p": ("µg", 1e6), "k1": ("ppm", 1), "gammaD": ("µg/h", 1e6), "k0D": ("µg", 1e6),
         "hT": ("µg", 1e6)}


#: issue 23 item 7: every coefficient's coverage at least this in every scenario
COVERAGE_TARGET = 0.93


def below_target(agg, target=COVERAGE_TARGET, alpha=0.05):
    """The cells whose coverage is below ``target``, and those significantly so.

    With n serials a true coverage of 95 % reads below 93 % by chance in a good share of
    cells (n = 100: 12 %; n = 30: 19 %), so an observed figure alone cannot show
    ">= 93 % in every cell".  Each cell is judged by the exact binomial test of
    H0 "coverage >= target": p = P(X <= x | n, target), x the covered serials; a cell is
    **significantly below** when p < alpha / m over the m scored cells (Bonferroni: the
    family-wise error of the whole table at most alpha).

    Parameters
    ----------
    agg : dict
        :func:`aggregate` result.
    target : float
        Coverage probability to hold (0..1).
    alpha : float
        Family-wise significance level.

    Returns
    -------
    dict
        ``cells`` (m), ``threshold`` (alpha / m), ``below`` [(scenario, key, coverage, n,
        p)] observed below ``target``, ``significant`` the part of it with p below the
        threshold.
    """
    from scipy.stats import binom

    cells = [(sc, k, c) for sc, a in agg.items() for k, c in a["coefficients"].items()
             if c["n"] > 0]
    thr = alpha / max(len(cells), 1)
    below, sig = [], []
    for sc, k, c in cells:
        if c["coverage"] >= target:
            continue
        x = int(round(c["coverage"] * c["n"]))
        pv = float(binom.cdf(x, c["n"], target))
        below.append((sc, k, c["coverage"], c["n"], pv))
        if pv < thr:
            sig.append(below[-1])
    return {"cells": len(cells), "threshold": thr, "below": below, "significant": sig}


def markdown(agg, meta, scenarios, ht_scenarios):
    """The study's report in Markdown.

    Parameters
    ----------
    agg : dict
        :func:`validation_study.aggregate` result.
    meta : dict
        Study settings (serials, seed, commit).
    scenarios : dict
        :data:`validation_study.SCENARIOS` (descriptions).
    ht_scenarios : tuple of str
        Scenarios whose full table is printed beside ``main``.

    Returns
    -------
    str
        The report (Markdown).
    """
    lines = [f"Study run: {meta['when']}, commit {meta['commit']}, seed {meta['seed']}, "
             f"{meta['wall_s']:.0f} s wall on {meta['workers']} worker(s); Monte Carlo: "
             f"{meta.get('mc', 'adaptive (JCGM 101 7.9)')}"
             + ("; --quick (1 h long launch, no ramp)" if meta.get("quick") else "") + ".", ""]
    for sc, a in agg.items():
        lines += [f"### Scenario `{sc}` — {a['accepted']} of {a['n']} serials accepted", "",
                  scenarios[sc][0] + ".", ""]
        if a["rejected"]:
            lines += ["Rejected: " + "; ".join(f"{v} × {k}" for k, v in
                                               a["rejection_reasons"].items()), ""]
        if sc == "main" or len(agg) == 1 or sc in ht_scenarios:
            lines += ["| coefficient | n | bias | ± s.e. | bias / u | rms error | mean u | "
                      "mean k | coverage |", "|---|---|---|---|---|---|---|---|---|"]
            for k, c in a["coefficients"].items():
                unit, sc_ = UNITS.get(k, ("", 1))
                # "rel": ppm of K1 = 1.30 mA/g (the simulator's nominal scale factor)
                s = 1e6 / 1.30 if sc_ == "rel" else sc_
                f = lambda x, s=s: x * s  # noqa: E731
                cv = f"{100 * c['coverage']:.1f} %" + (" (interval)" if c["interval"] else "")
                lines.append(f"| {k} | {c['n']} | {f(c['bias']):.3g} {unit} | "
                             f"{f(c['bias_se']):.2g} | {c['bias_in_u']:+.2f} | "
                             f"{f(c['rms_err']):.3g} | {f(c['mean_u']):.3g} | "
                             + ("–" if c.get("mean_k") is None else f"{c['mean_k']:.2f}")
                             + f" | {cv} |")
            lines.append("")
        fl = ", ".join(f"`{c}` {100 * v:.0f} %" for c, v in a["flags"].items())
        lines += [f"Flags fired (share of accepted serials): {fl}; serials with a "
                  f"deviation note: {100 * a['with_notes']:.0f} %. Expected to fire: "
                  + (", ".join(f"`{c}`" for c in a["expected_flags"]) or "none") + ".", ""]
    if len(agg) > 1:
        names = list(agg)
        keys = [k for k in UNITS if any(k in agg[n]["coefficients"] for n in names)]
        lines += ["### Coverage (bias / u) of every coefficient in every scenario", "",
                  "| coefficient | " + " | ".join(f"`{n}`" for n in names) + " |",
                  "|---|" + "---|" * len(names)]
        for k in keys:
            cells = []
            for n in names:
                c = agg[n]["coefficients"].get(k)
                cells.append("–" if c is None else
                             f"{100 * c['coverage']:.0f} % ({c['bias_in_u']:+.1f})")
            lines.append(f"| {k} | " + " | ".join(cells) + " |")
        lines.append("")
    j = below_target(agg)
    lines += [f"### Coverage >= {100 * COVERAGE_TARGET:.0f} % (issue 23 item 7), judged per cell",
              "", f"{j['cells']} cells scored; exact binomial test of H0 \"coverage >= "
              f"{100 * COVERAGE_TARGET:.0f} %\" per cell, Bonferroni threshold "
              f"p < {j['threshold']:.2g} (family-wise 5 %).", "",
              "**Significantly below: "
              + (", ".join(f"`{sc}` {k} {100 * c:.0f} % of {n} (p = {pv:.1g})"
                           for sc, k, c, n, pv in j["significant"]) or "none") + ".**", "",
              "Observed below without significance (chance level at these n): "
              + (", ".join(f"`{sc}` {k} {100 * c:.0f} % (p = {pv:.2f})"
                           for sc, k, c, n, pv in j["below"] if (sc, k, c, n, pv)
                           not in j["significant"]) or "none") + ".", ""]
    return "\n".join(lines)
