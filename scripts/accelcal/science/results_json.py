"""results.json: the unit tables and the one builder of its entries.

Every field of results.json (docs/spec/results-format.md and its additions) is
made here, from what the steps computed; the steps themselves never format.
The statement grows in three stages, each a new dict (nothing is changed in
place):

1. :func:`measured` -- after the measurement (coefficients without U,
   per_temperature, temperature_models, quality_flags known then,
   drift_correction, allan, stability_launches);
2. :func:`evaluated` -- U in the coefficients (:func:`with_uncertainty`),
   uncertainty_budget, conformity, conformity_statement, provenance;
3. :func:`statement` (templates fingerprint, signature) and :func:`with_ids`
   (certificate id, revision, supersedes) when the certificate is issued.

Key order is part of the bytes of results.json (and of its sha256 in the
register): each stage appends its keys in the documented order.
"""
from __future__ import annotations

import math

import numpy as np

#: Unit of every coefficient of results.json ``coefficients`` (and of the hinge series of
#: ``temperature_models``, which carry the names of the coefficients at T0).
COEFF_UNITS = {
    "K0": "mA", "K1": "mA/g", "K2": "mA/g^2", "K3": "mA/g^3", "MO": "mA/g", "MP": "mA/g",
    "MiP": "mA/g^2", "k0": "g", "k2": "g/g^2", "k3": "g/g^3", "deltaO": "rad", "deltaP": "rad",
    "deltaIP": "g/g^2", "lambdaT1": "g/degC", "lambdaT2": "g/degC", "betaT1": "ppm/degC",
    "betaT2": "ppm/degC", "gammaOT1": "rad/degC", "gammaOT2": "rad/degC",
    "gammaPT1": "rad/degC", "gammaPT2": "rad/degC", "hT": "g", "k0L": "g", "gammaD": "g/h",
    "k0D": "g", "k0F": "g", "k0_random": "g", "k1": "ppm", "p": "g", "bias_instability": "g",
}

#: Unit of the per-run coefficients of eq. 1 (``per_temperature[]``; M is MO on mount OA,
#: MP on mount PA).
PER_RUN_UNITS = {"K0": "mA", "K1": "mA/g", "K2": "mA/g^2", "K3": "mA/g^3",
                 "M": "mA/g", "MiP": "mA/g^2"}

#: Fields a certificate's id block puts first (results-format.md).
_HEAD = ("format_version", "lot", "serial", "product")


def entry(key, value, reason_text=None, U=None, k=None):
    """One coefficient entry of results.json (unit from :data:`COEFF_UNITS`).

    ``reason_text`` is used only when ``value`` is missing (null with reason).
    """
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return {"value": None, "unit": COEFF_UNITS[key], "U": None, "k": None,
                "reason": reason_text or "not determined"}
    return {"value": float(value), "unit": COEFF_UNITS[key],
            "U": None if U is None else float(U), "k": None if k is None else float(k)}


def clean(o):
    """numpy scalars -> Python, NaN -> None, recursively (JSON has no NaN)."""
    t = type(o)     # the common exact types first: ≈ 3,000 values a results.json
    if t is float:
        return o if math.isfinite(o) else None
    if t is str or t is int or t is bool or o is None:
        return o
    if isinstance(o, dict):
        return {k: clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return clean(o.tolist())
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    return o


# -------------------------------------------------------------------------- stage 1
def temperature_models(fits):
    """The ``temperature_models`` section of results.json.

    Parameters
    ----------
    fits : dict
        {name: :func:`accelcal.science.temperature.hinge_fit` result with ``dT_C`` and
        ``runs`` added}; the unit of each is :data:`COEFF_UNITS` of its name.

    Returns
    -------
    dict
        Per name: ``unit`` (u), ``slope_unit`` (u/degC), ``value_at_T0``,
        ``slope_above``, ``slope_below`` (null where no run lies on that
        side), ``n_runs``, ``n_above``, ``n_below``, ``dof`` (runs minus
        fitted parameters), ``residual_rms`` (root mean square of the hinge
        residuals, u), ``residual_sd`` (sqrt(sum r^2 / dof), u; null when
        dof = 0: three runs determine the hinge exactly),
        ``max_abs_residual`` (u) and ``residuals`` per run (u), so a
        temperature dependence that is not a hinge is visible.
    """
    def num(v):
        v = float(v)
        return v if np.isfinite(v) else None

    out = {}
    for name, h in fits.items():
        r = np.asarray(h["residuals"], dtype=float)
        dof = int(h["dof"])
        u = COEFF_UNITS.get(name, "")
        out[name] = {
            "unit": u, "slope_unit": f"{u}/degC" if u else "1/degC",
            "value_at_T0": num(h["value_at_T0"]),
            "slope_above": num(h["slope_above"]) if h["n_above"] else None,
            "slope_below": num(h["slope_below"]) if h["n_below"] else None,
            "n_runs": int(r.size), "n_above": int(h["n_above"]), "n_below": int(h["n_below"]),
            "dof": dof,
            "residual_rms": float(np.sqrt(np.mean(r**2))),
            "residual_sd": float(np.sqrt(np.sum(r**2) / dof)) if dof > 0 else None,
            "max_abs_residual": float(np.max(np.abs(r))),
            "residuals": [{"mount": m, "setpoint_C": int(s), "dT_C": float(d),
                           "residual": float(x)}
                          for (m, s), d, x in zip(h.get("runs", []), h.get("dT_C", []), r)],
        }
    return out


def per_temperature(run):
    """One ``per_temperature[]`` item: a solved run's eq. 1 solution (:data:`PER_RUN_UNITS`)."""
    c = run["lsq"]["coeffs"]
    return {
        "mount": run["mount"], "setpoint_C": int(run["setpoint_C"]),
        "temperature_C": round(run["temperature_C"], 6),
        **{k: float(c[k]) for k in ("K0", "K1", "K2", "K3", "M")},
        "MiP": float(c["MiP"]) if "MiP" in c else None,
        "closed_form_minus_lsq": {k: float(run["cf"][k] - c[k]) for k in c},
        "rms_residual_mA": float(run["lsq"]["rms_residual_mA"]),
        # mean residual of each position J = 1..9 over the strokes (model adequacy)
        "position_residuals_mA": [float(x) for x in run["lsq"]["residuals_mA"].mean(axis=0)],
        "n_strokes": int(run["Y_mA"].shape[0]),
        "excluded_readings": run["counts"],
    }


def drift_correction(run):
    """One ``drift_correction[]`` item: the run's drift rate and block temperatures."""
    return {"mount": run["mount"], "setpoint_C": int(run["setpoint_C"]),
            "rate_C_per_h": float(run["drift_rate_C_per_s"] * 3600.0),
            "block_T_resid_sd_C": float(run["block_T_resid_sd_C"]),
            "block_T_span_C": float(np.ptp(run["block_T_C"]))}


def stability_launches(details, T0_correction_g):
    """``stability_launches``: the launch means behind k0L, or None without them.

    ``details``: :func:`accelcal.science.stability.random_components` ``details``;
    ``T0_correction_g``: lambdaT * (median launch temperature - T0) removed
    from each launch (:func:`accelcal.science.serial_flags.launches_at_T0`).
    """
    if details.get("launch_means_g") is None:
        return None
    # behind k0L = tP * std(launch means): plotted on earlier certificates, kept here
    return {
        "launch_means_g": [float(x) for x in details["launch_means_g"]],
        "launch_window_s": (None if details.get("launch_window_s") is None
                            else float(details["launch_window_s"])),
        "longest_launch": int(details["longest_launch"]) + 1,   # 1-based, as printed
        "T0_correction_g": [float(x) for x in T0_correction_g],
    }


def measured(meta, serial, coefficients, runs, fits, flags, stability, T0_correction_g):
    """results.json after the measurement: everything but U, conformity and provenance.

    Parameters
    ----------
    meta : dict
        lot.yaml (``lot``, ``product``, ``reference_temperature_C``,
        ``stand.g_local_m_s2``).
    serial : str
    coefficients : dict
        {key: :func:`entry`}; written in :data:`COEFF_UNITS` order.
    runs : sequence of dict
        Solved runs after the drift correction.
    fits : dict
        Hinge fits (:func:`accelcal.science.tumble_runs.temperature_models`).
    flags : list of dict
        Quality flags known before the uncertainty evaluation.
    stability : dict
        :func:`accelcal.science.stability.random_components` result.
    T0_correction_g : list of float
        Per-launch correction to T0, g.
    """
    results = {
        "format_version": 1,
        "lot": meta["lot"], "serial": serial, "product": meta["product"],
        "reference_temperature_C": float(meta["reference_temperature_C"]),
        "g_local_m_s2": float(meta["stand"]["g_local_m_s2"]),
        "coefficients": {k: coefficients[k] for k in COEFF_UNITS if k in coefficients},
        "per_temperature": [per_temperature(r) for r in runs],
        # hinge fits with their residuals, so a non-hinge T dependence is visible
        "temperature_models": temperature_models(fits),
        # completed after the uncertainty evaluation (evaluated)
        "quality_flags": list(flags),
        "drift_correction": [drift_correction(r) for r in runs],
    }
    if stability.get("allan"):
        results["allan"] = stability["allan"]
    launches = stability_launches(stability.get("details") or {}, T0_correction_g)
    if launches is not None:
        results["stability_launches"] = launches
    return results


# -------------------------------------------------------------------------- stage 2
def with_uncertainty(results, ub, flags):
    """``results`` with U (and intervals) in its coefficients and the final flags.

    ``ub``: :func:`accelcal.uncertainty.evaluation.evaluate` result; a coefficient with a
    value gets ``U``, ``k`` and, where evaluated, ``coverage_interval``,
    ``coverage_probability``, ``U_basis`` (in that order).
    """
    coeffs = {}
    for key, e in results["coefficients"].items():
        u = ub["coefficients"].get(key)
        if u is not None and e.get("value") is not None:
            e = {**e, "U": u["U"], "k": u["k"],
                 **{x: u[x] for x in ("coverage_interval", "coverage_probability", "U_basis")
                    if x in u}}
        coeffs[key] = e
    out = {**results, "coefficients": coeffs, "quality_flags": list(flags)}
    if ub.get("stand_figures"):   # figures of the stand, apart from the item's (issue 23)
        out["stand_figures"] = ub["stand_figures"]
    return out


def budget_record(ub, coeffs):
    """The uncertainty budget of every coefficient for results.json (audits).

    ``u`` values are standard uncertainties in the coefficient's unit; the
    certificate prints the main coefficients' budget, this holds all of them,
    with the first-order (JCGM 100) cross-check where evaluated.
    """
    keep = ("source", "key", "u", "u_gum", "distribution", "model")
    per = {}
    for key, rows in ub["budget"].items():
        e = coeffs.get(key, {})
        per[key] = {"unit": e.get("unit"), "u": ub["u"].get(key),
                    "u_first_order": ub["u_gum"].get(key),
                    "sources": [{("u_first_order" if k == "u_gum" else k): b[k]
                                 for k in keep if k in b} for b in rows]}
    return {"method": "Monte Carlo propagation through the whole solve (JCGM 101:2008); "
                      "random components: chi-square / Student-t intervals",
            "draws": ub["draws"], "seed": str(ub["seed"]),  # > 2**63: a string for JSON readers
            # JCGM 101 7.9 adaptive procedure: batches, draws per batch, stable or stopped
            **({"monte_carlo": ub["monte_carlo"]} if ub.get("monte_carlo") else {}),
            "coverage_probability": ub["coverage_probability"], "coefficients": per}


def provenance(lot_yaml_sha256, input_hashes, version, cfg_sha):
    """``provenance``: every input with its sha256, the software version, the config hash."""
    return {"inputs": [{"file": "lot.yaml", "sha256": lot_yaml_sha256}]
            + [{"file": f, "sha256": h} for f, h in sorted(input_hashes.items())],
            "software_version": version, "config_sha256": cfg_sha}


def evaluated(results, ub, conformity, conformity_statement, prov):
    """The statement without certificate id: ``results`` (from :func:`with_uncertainty`)
    plus uncertainty_budget, conformity, conformity_statement and provenance, in JSON
    types (:func:`clean`)."""
    return clean({**results, "uncertainty_budget": budget_record(ub, results["coefficients"]),
                  "conformity": conformity, "conformity_statement": conformity_statement,
                  "provenance": prov})
