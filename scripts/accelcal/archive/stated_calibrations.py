"""The stand's stated calibrations and the laboratory's policy when one is missing.

archive-format.md ("Thermal history and stated calibrations") lets lot.yaml state
the calibrated values of the stand: the sense resistors' limit of error, their
temperature coefficient and whether they sit in the chamber, the limit of
g_local, the fixture alignment, the item-vs-sensor temperature, the voltmeter's
integral non-linearity and the calibration certificates.  Each enters the
uncertainty budget as stated (:mod:`accelcal.uncertainty.budget_sources`).  When one is
missing, config ``uncertainty.stated_calibrations.missing`` decides
(docs/uncertainty.md § 1, "Stated calibrations"):

``refuse``  no certificate; the rejection names the missing field
            (:func:`refusal_reasons`);
``assume``  (default: archived lots stay certifiable) a conservative limit
            (``uncertainty.stated_calibrations.assumed``, sources in
            docs/uncertainty.md), printed on the certificate as assumed and
            flagged ``stand_limit_assumed`` naming the field
            (:func:`assumed_flags`).

Never a limit that is neither stated nor shown.  Units: ohm, 1/degC, m/s^2,
rad, degC, V.
"""
from __future__ import annotations

#: The stated calibrations: field -> its path in lot.yaml (in certificate order).
FIELDS = {
    "sense_resistor_ohm": ("stand", "uncertainty", "sense_resistor_ohm"),
    "sense_resistor_tempco_ppm_per_C": ("stand", "uncertainty",
                                        "sense_resistor_tempco_ppm_per_C"),
    "sense_resistor_in_chamber": ("stand", "uncertainty", "sense_resistor_in_chamber"),
    "g_local_uncertainty_m_s2": ("stand", "g_local_uncertainty_m_s2"),
    "fixture_alignment_rad": ("stand", "uncertainty", "fixture_alignment_rad"),
    "item_temperature_C": ("stand", "uncertainty", "item_temperature_C"),
    "voltmeter_linearity_pct_of_range": ("stand", "uncertainty",
                                         "voltmeter_linearity_pct_of_range"),
    "calibration_certificates": ("stand", "calibration_certificates"),
}

#: Conservative limits taken when a field is missing and the policy is ``assume``
#: (``sense_resistor_in_chamber`` missing: where the resistor sits is unknown, and both
#: its effects are counted, the chamber's excursion and the lab air's band)
#: (config ``uncertainty.stated_calibrations.assumed`` overrides each; the reasons
#: for each number are in docs/uncertainty.md).  The voltmeter's non-linearity has
#: no number of its own: it is taken as the stated range term (it is part of the
#: accuracy specification that bounds every reading).
DEFAULT_ASSUMED = {
    "sense_resistor_ppm": 110.0,                 # of the stated value, relative
    "sense_resistor_tempco_ppm_per_C": 50.0,
    "g_local_uncertainty_m_s2": 1.0e-3,
    "fixture_alignment_rad": 5.0e-4,
    "item_temperature_C": 1.0,
}

#: Resistor outside the chamber: the lab's air within +- this of the temperature its
#: stated value refers to (config ``uncertainty.stated_calibrations.lab_temperature_C``).
DEFAULT_LAB_TEMPERATURE_C = 2.0


def policy(cfg):
    """The laboratory's policy: (``missing``, ``assumed`` limits, lab temperature degC).

    Parameters
    ----------
    cfg : dict
        Configuration; ``uncertainty.stated_calibrations`` (optional, schema-checked).

    Returns
    -------
    (str, dict, float)
        ``"assume"`` or ``"refuse"``; :data:`DEFAULT_ASSUMED` updated by the
        config; the lab-temperature limit, degC.
    """
    sc = (cfg.get("uncertainty") or {}).get("stated_calibrations") or {}
    assumed = {**DEFAULT_ASSUMED, **(sc.get("assumed") or {})}
    return (sc.get("missing", "assume"), assumed,
            float(sc.get("lab_temperature_C", DEFAULT_LAB_TEMPERATURE_C)))


def _get(meta, path):
    v = meta
    for p in path:
        if not isinstance(v, dict) or p not in v:
            return None
        v = v[p]
    return v


def uncertified_roles(meta):
    """Equipment roles of ``stand.equipment`` without a ``calibration_certificates`` entry.

    Parameters
    ----------
    meta : dict
        Validated lot.yaml.

    Returns
    -------
    list of str
        The roles, in ``stand.equipment`` order.
    """
    stand = meta.get("stand") or {}
    have = {c.get("role") for c in stand.get("calibration_certificates") or []}
    return [e["role"] for e in stand.get("equipment") or [] if e.get("role") not in have]


def missing_fields(meta):
    """Stated-calibration fields that lot.yaml does not state, in :data:`FIELDS` order.

    ``calibration_certificates`` counts as missing when absent or when an
    equipment role has no certificate in it.

    Parameters
    ----------
    meta : dict
        Validated lot.yaml.

    Returns
    -------
    list of str
    """
    out = [f for f, path in FIELDS.items() if _get(meta, path) is None]
    if "calibration_certificates" not in out and uncertified_roles(meta):
        out.append("calibration_certificates")
    return out


def field_text(field, meta=None):
    """The field as lot.yaml spells its place (``stand.uncertainty.x``), with roles.

    Parameters
    ----------
    field : str
        A key of :data:`FIELDS`.
    meta : dict, optional
        Validated lot.yaml: for ``calibration_certificates``, the roles without one.

    Returns
    -------
    str
    """
    txt = ".".join(FIELDS[field])
    if field == "calibration_certificates" and meta is not None and \
            _get(meta, FIELDS[field]) is not None:
        txt += " (no certificate for " + ", ".join(uncertified_roles(meta)) + ")"
    return txt


def refusal_reasons(meta, cfg, line_of=None):
    """Reasons not to issue a certificate under the ``refuse`` policy (else []).

    Parameters
    ----------
    meta : dict
        Validated lot.yaml.
    cfg : dict
    line_of : callable, optional
        ``line_of(path tuple) -> int or None`` (the line of the nearest
        mapping that is present in lot.yaml).

    Returns
    -------
    list of dict
        rejected.json reasons ``{file: "lot.yaml", line, message}``, one per
        missing field.
    """
    missing, _, _ = policy(cfg)
    if missing != "refuse":
        return []
    out = []
    for f in missing_fields(meta):
        path = FIELDS[f]
        line = line_of(path) if line_of is not None else None
        out.append({"file": "lot.yaml", "line": line,
                    "message": f"lot.yaml: {field_text(f, meta)} is not stated, and the "
                               "laboratory's policy (config uncertainty.stated_calibrations."
                               "missing: refuse) issues no certificate without it: state the "
                               "calibrated value in lot.yaml"})
    return out


def _entry(value, text, field=None):
    """One resolved calibration: value, how it was obtained, the field if assumed."""
    return {"value": value, "text": text, "assumed": field}


def resolve(meta, cfg, R_ohm, range_term_V):
    """The stated calibrations of one serial, each stated or assumed by the policy.

    Parameters
    ----------
    meta : dict
        Validated lot.yaml.
    cfg : dict
    R_ohm : float
        The serial's stated sense-resistor value, ohm.
    range_term_V : float
        The voltmeter's stated range term (pct_of_range/100 * range), V: the
        assumed non-linearity limit.

    Returns
    -------
    dict
        {name: {"value", "text", "assumed"}} for ``resistor_ohm`` (limit, ohm),
        ``tempco_per_C`` (relative limit per degC), ``in_chamber`` (bool, None: unknown),
        ``lab_temperature_C`` (degC), ``g_local_m_s2`` (limit), ``fixture_rad``,
        ``item_temperature_C``, ``linearity_V`` (limit, V), ``certificates``
        (list); ``assumed`` is None when stated, else the field.  Under
        ``refuse`` a missing field is resolved as under ``assume`` (the serial
        is refused before it is certified: :func:`refusal_reasons`).
    """
    _, a, lab_C = policy(cfg)
    st = meta.get("stand") or {}
    su = st.get("uncertainty") or {}
    out = {}

    def pick(name, field, stated, assumed_value, unit_text, unit=""):
        v = _get(meta, FIELDS[field])
        if v is not None:
            shown = (("in the chamber" if v else "outside the chamber") if isinstance(v, bool)
                     else f"±{v:g} {unit}".rstrip())
            out[name] = _entry(stated(v), f"{shown} (stated, {field_text(field)})")
        else:
            out[name] = _entry(assumed_value, f"assumed {unit_text} (not stated in lot.yaml: "
                               "laboratory policy, docs/uncertainty.md)", field)

    r_rel = float(a["sense_resistor_ppm"]) * 1e-6
    pick("resistor_ohm", "sense_resistor_ohm", float, r_rel * float(R_ohm),
         f"{a['sense_resistor_ppm']:g} ppm of {float(R_ohm):g} ohm", "ohm")
    pick("tempco_per_C", "sense_resistor_tempco_ppm_per_C", lambda v: float(v) * 1e-6,
         float(a["sense_resistor_tempco_ppm_per_C"]) * 1e-6,
         f"{a['sense_resistor_tempco_ppm_per_C']:g} ppm/°C", "ppm/°C")
    pick("in_chamber", "sense_resistor_in_chamber", bool, None,
         "unknown whether in the chamber: both the chamber's excursion and the lab air "
         "counted")
    out["lab_temperature_C"] = _entry(lab_C, f"config uncertainty.stated_calibrations."
                                             f"lab_temperature_C = {lab_C:g} °C")
    pick("g_local_m_s2", "g_local_uncertainty_m_s2", float,
         float(a["g_local_uncertainty_m_s2"]), f"{a['g_local_uncertainty_m_s2']:g} m/s²",
         "m/s²")
    pick("fixture_rad", "fixture_alignment_rad", float, float(a["fixture_alignment_rad"]),
         f"{a['fixture_alignment_rad']:g} rad", "rad")
    pick("item_temperature_C", "item_temperature_C", float, float(a["item_temperature_C"]),
         f"{a['item_temperature_C']:g} °C", "°C")
    pick("linearity_V", "voltmeter_linearity_pct_of_range",
         lambda v: float(v) / 100.0 * float(su["voltmeter_range_V"]), float(range_term_V),
         f"{range_term_V:.3g} V, the stated range term", "% of range")
    certs = st.get("calibration_certificates")
    roles = uncertified_roles(meta)
    out["certificates"] = _entry(list(certs or []), "one per equipment role (stated, "
                                 "stand.calibration_certificates)",
                                 "calibration_certificates" if certs is None or roles
                                 else None)
    if out["certificates"]["assumed"]:
        out["certificates"]["text"] = (f"{field_text('calibration_certificates', meta)} "
                                       "not stated: traceability rests on the equipment's "
                                       "calibration due dates alone")
    return out


def assumed(resolved):
    """The resolved calibrations that were assumed, in :data:`FIELDS` order.

    Parameters
    ----------
    resolved : dict
        :func:`resolve` result.

    Returns
    -------
    list of (str, str)
        (field, how its limit was taken).
    """
    got = {e["assumed"]: e["text"] for e in resolved.values() if e.get("assumed")}
    return [(f, got[f]) for f in FIELDS if f in got]


def assumed_flags(ub):
    """``stand_limit_assumed`` quality flags, one per assumed field (results.json form).

    Parameters
    ----------
    ub : dict
        :func:`accelcal.uncertainty.evaluation.evaluate` result (``inputs.assumed``).

    Returns
    -------
    list of dict
        ``{code, message, file: "lot.yaml", line: None}``.
    """
    return [{"code": "stand_limit_assumed",
             "message": f"{'.'.join(FIELDS[f])}: {text}",
             "file": "lot.yaml", "line": None}
            for f, text in (ub.get("inputs") or {}).get("assumed", [])]
