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

    Returns
    -------
    dict
        ``value``, ``unit``, ``U``, ``k`` (and ``reason`` when null).

    Parameters
    ----------
    key : str
        Coefficient name (a key of :data:`COEFF_UNITS`).
    value : float or None
        Value in the coefficient's unit; None or NaN for a null entry.
    reason_text : str, optional
        Why the value is null.
    U, k : float, optional
        Expanded uncertainty (the coefficient's unit) and coverage factor.
    """
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return {"value": None, "unit": COEFF_UNITS[key], "U": None, "k": None,
                "reason": reason_text or "not determined"}
    return {"value": float(value), "unit": COEFF_UNITS[key],
            "U": None if U is None else float(U), "k": None if k is None else float(k)}


def clean(o):
    """numpy scalars -> Python, NaN -> None, recursively (JSON has no NaN).

    Parameters
    ----------
    o : object
        A value of a results.json being built (dicts, lists, numpy scalars and arrays).

    Returns
    -------
    object
        The same structure in JSON types; NaN and infinity become None.
    """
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
    """One ``per_temperature[]`` item: a solved run's eq. 1 solution (:data:`PER_RUN_UNITS`).

    Parameters
    ----------
    run : dict
        A solved run (:func:`accelcal.science.tumble_runs.solve_run`).

    Returns
    -------
    dict
        The ``per_temperature[]`` item (coefficients in :data:`PER_RUN_UNITS`, residuals in mA).
    """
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
    """One ``drift_correction[]`` item: the run's drift rate and block temperatures.

    Parameters
    ----------
    run : dict
        A solved run (``drift_rate_C_per_s`` in degC/s, ``block_T_C`` in degC).

    Returns
    -------
    dict
        ``mount``, ``setpoint_C``, ``rate_C_per_h`` (degC/h), ``block_T_resid_sd_C`` and
        ``block_T_span_C`` (degC).
    """
    return {"mount": run["mount"], "setpoint_C": int(run["setpoint_C"]),
            "rate_C_per_h": float(run["drift_rate_C_per_s"] * 3600.0),
            "block_T_resid_sd_C": float(run["block_T_resid_sd_C"]),
            "block_T_span_C": float(np.ptp(run["block_T_C"]))}


def stability_launches(details, T0_correction_g):
    """``stability_launches``: the launch means behind k0L, or None without them.

    ``details``: :func:`accelcal.science.stability.random_components` ``details``;
    ``T0_correction_g``: lambdaT * (median launch temperature - T0) removed
    from each launch (:func:`accelcal.science.serial_flags.launches_at_T0`).

    Returns
    -------
    dict or None
        results.json ``stability_launches`` (means in g, window in s, 1-based longest launch).

    Parameters
    ----------
    details : dict
        ``details`` of :func:`accelcal.science.stability.random_components`.
    T0_correction_g : list of float
        Per-launch correction to T0, g.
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

    Returns
    -------
    dict
        results.json without U, conformity and provenance, keys in the documented order.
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

    Returns
    -------
    dict
        A new results dict: U, k and intervals in the coefficients, ``quality_flags``.

    Parameters
    ----------
    results : dict
        :func:`measured` result.
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result.
    flags : list of dict
        Every quality flag, in certificate order.
    """
    coeffs = {}
    for key, e in results["coefficients"].items():
        u = ub["coefficients"].get(key)
        if u is not None and e.get("value") is not None:
            e = {**e, "U": u["U"], "k": u["k"],
                 **{x: u[x] for x in ("coverage_interval", "coverage_probability", "U_basis")
                    if x in u}}
            e = _with_u(e, ub["u"].get(key))
        coeffs[key] = e
    out = {**results, "coefficients": coeffs, "quality_flags": list(flags)}
    if ub.get("stand_figures"):   # figures of the stand, apart from the item's (issue 23)
        out["stand_figures"] = ub["stand_figures"]
    return out


def _with_u(e, u):
    """The entry with ``u`` right after a numeric ``U`` (issue 24; U == k * u exactly)."""
    if e.get("U") is None or u is None:
        return e
    out = {}
    for k, v in e.items():
        out[k] = v
        if k == "U":
            out["u"] = float(u)
    return out


def exact_u(U, k, u=None):
    """(U, u) with ``k * u == U`` to the last bit.

    ``u`` (default U / k) or a neighbouring double when one satisfies it;
    otherwise U itself is moved to k * u (at most a few units in its last
    place: not every double is a product k * u).

    Parameters
    ----------
    U : float
        Expanded uncertainty, the coefficient's unit.
    k : float
        Coverage factor.
    u : float, optional
        Standard uncertainty as evaluated.

    Returns
    -------
    (U, u) : float, float
    """
    u = U / k if u is None else u
    for cand in (u, U / k):
        for d in (0, 1, -1, 2, -2):
            x = cand
            for _ in range(abs(d)):
                x = math.nextafter(x, math.inf if d > 0 else -math.inf)
            if k * x == U:
                return U, x
    return k * u, u


def consistent_u(ub):
    """``ub`` with U == k * u for every coefficient (a new dict).

    Every numeric U with its k gets its standard uncertainty ``u`` such that the
    product is exact (:func:`exact_u`); the budget's ``u`` follows.

    Parameters
    ----------
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result.

    Returns
    -------
    dict
        ``ub`` with ``coefficients[key]["U"]`` and ``u[key]`` consistent.
    """
    coeffs, us = dict(ub["coefficients"]), dict(ub["u"])
    for key, c in ub["coefficients"].items():
        if c.get("U") is None or not c.get("k"):
            continue
        U, u = exact_u(float(c["U"]), float(c["k"]), us.get(key))
        coeffs[key] = {**c, "U": U}
        us[key] = u
    return {**ub, "coefficients": coeffs, "u": us}


def compensation(results, ub):
    """The ``compensation`` block (issue 24; docs/compensation.md), or None.

    Parameters
    ----------
    results : dict
        results.json after :func:`with_uncertainty` (coefficients with ``u``,
        temperature_models, per_temperature).
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result (``covariance``: the
        Monte Carlo draws' covariance of the coefficients, the same draws as U).

    Returns
    -------
    dict or None
        ``model``, ``reference_temperature_C``, ``temperature_range_C``,
        ``parameters``, ``units``, ``values``, ``covariance``, ``model_term``,
        ``hysteresis_in_use``; None without a covariance.
    """
    from . import compensation as cp

    cov = ub.get("covariance")
    if not cov:
        return None
    co = results["coefficients"]
    keys = list(cov["keys"])
    params = [p for p in cp.PARAMETERS if p in keys and co.get(p, {}).get("value") is not None
              and co[p].get("u") is not None]
    idx = [keys.index(p) for p in params]
    C = np.asarray(cov["matrix"])[np.ix_(idx, idx)]
    T0 = results["reference_temperature_C"]
    sps = [r["setpoint_C"] for r in results["per_temperature"]]
    rng = [float(min(sps)), float(max(sps))]
    mt = cp.model_terms(co, results.get("temperature_models", {}), T0, rng)
    hT = co.get("hT") or {}
    u_h = cp.hysteresis_in_use(co)
    return {
        "model": cp.MODEL_TEXT, "reference_temperature_C": T0, "temperature_range_C": rng,
        "acceleration_limit_g": cp.A_LIMIT_G,
        "parameters": params, "units": [COEFF_UNITS[p] for p in params],
        "values": [co[p]["value"] for p in params],
        "covariance": [[float(x) for x in row] for row in C],
        "model_term": [float(mt[p]) for p in params],
        "hysteresis_in_use": {
            "u_g": u_h, "hT_g": hT.get("value"), "u_hT_g": hT.get("u"),
            "basis": "bias on a branch of the loop, +-hT/2 from its centre (which branch is "
                     "unknown in use): two-point, u^2 = (hT^2 + u(hT)^2) / 4"},
    }


def budget_record(ub, coeffs):
    """The uncertainty budget of every coefficient for results.json (audits).

    ``u`` values are standard uncertainties in the coefficient's unit; the
    certificate prints the main coefficients' budget, this holds all of them,
    with the first-order (JCGM 100) cross-check where evaluated.

    Returns
    -------
    dict
        results.json ``uncertainty_budget``: method, draws, seed (a string), coverage
        probability and, per coefficient, its unit, u, u_first_order and sources.

    Parameters
    ----------
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result.
    coeffs : dict
        results.json ``coefficients`` (their units).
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
    """``provenance``: every input with its sha256, the software version, the config hash.

    Parameters
    ----------
    lot_yaml_sha256 : str
        sha256 (hex) of lot.yaml.
    input_hashes : dict
        {file relative to the lot folder: sha256} of every file read.
    version : str
        Software version (``accelcal <VERSION>``).
    cfg_sha : str
        :func:`accelcal.run.fingerprint.config_sha256` of the configuration.

    Returns
    -------
    dict
        results.json ``provenance``.
    """
    return {"inputs": [{"file": "lot.yaml", "sha256": lot_yaml_sha256}]
            + [{"file": f, "sha256": h} for f, h in sorted(input_hashes.items())],
            "software_version": version, "config_sha256": cfg_sha}


def evaluated(results, ub, conformity, conformity_statement, prov):
    """The statement without certificate id: ``results`` (from :func:`with_uncertainty`)
    plus uncertainty_budget, conformity, conformity_statement and provenance, in JSON
    types (:func:`clean`).

    Returns
    -------
    dict
        The statement without certificate id, in JSON types.

    Parameters
    ----------
    results : dict
        :func:`with_uncertainty` result.
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result.
    conformity : list of dict
        results.json ``conformity`` (:func:`accelcal.uncertainty.conformity.judge`).
    conformity_statement : dict
        The serial's statement of conformity.
    prov : dict
        :func:`provenance` result.
    """
    comp = compensation(results, ub)
    return clean({**results, "uncertainty_budget": budget_record(ub, results["coefficients"]),
                  **({"compensation": comp} if comp else {}),
                  "conformity": conformity, "conformity_statement": conformity_statement,
                  "provenance": prov})
