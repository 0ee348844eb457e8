"""The results and metadata of the DCC's measurement result: every coefficient of
results.json with its uncertainty, the compensation block, the quality flags and the
conformity of each characteristic (:func:`accelcal.issuance.dcc.build`)."""
from __future__ import annotations

from .dcc import DERIVED_U, coefficient_uncertainty, quantity, real, unit_note
from .dcc_units import dsi_unit, number, product_unit, to_si


def _labels():
    """Coefficient key -> words, as the certificate's tables name them."""
    from .report import COEFF_ROWS, RANDOM_ROWS, TEMP_ROWS

    return dict(COEFF_ROWS + TEMP_ROWS + RANDOM_ROWS)


def results(doc, mr, res):
    """``results``: one ``result`` per coefficient (results.json order), refType
    ``accelcal_<key>``; the compensation block when results.json has one.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    mr : lxml.etree._Element
        ``measurementResult``.
    res : dict
        results.json of the certificate.
    """
    labels = _labels()
    rs = doc.el(mr, "dcc:results")
    for key, e in res["coefficients"].items():
        r = doc.el(rs, "dcc:result", ref=key)
        doc.text(r, "dcc:name", f"{key}: {labels.get(key, key)} ({unit_note(e['unit'])})")
        data = doc.el(r, "dcc:data")
        q = doc.el(data, "dcc:quantity")
        doc.text(q, "dcc:name", key)
        if e.get("value") is None:
            doc.text(q, "dcc:noQuantity", e.get("reason") or "not determined")
            continue
        unc = coefficient_uncertainty(e, res, key)
        if unc and unc.get("u_derived"):
            doc.text(q, "dcc:description", DERIVED_U)
        real(doc, q, key, e["value"], e["unit"], unc)
    if res.get("compensation"):
        compensation(doc, rs, res)


def compensation(doc, rs, res):
    """The ``compensation`` block of results.json as a result ``accelcal_compensation``:
    the model (text), T0, the tested range, the parameters (SI), their covariance matrix
    (unit: the product of the two parameters' units, SI), the model term.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    rs : lxml.etree._Element
        ``results``.
    res : dict
        results.json of the certificate.
    """
    comp = res["compensation"]
    co = res["coefficients"]
    params = list(comp.get("parameters") or [])
    units = list(comp.get("units") or [co[p]["unit"] for p in params])
    values = list(comp.get("values") or [co[p]["value"] for p in params])
    r = doc.el(rs, "dcc:result", ref="compensation")
    doc.text(r, "dcc:name", "compensation of the accelerometer over the tested temperature "
             "range (results.json compensation)")
    data = doc.el(r, "dcc:data")
    doc.text(data, "dcc:text", comp.get("model", ""), ref="compensationModel")
    quantity(doc, data, "reference temperature T0", "reference_temperature_C",
             comp["reference_temperature_C"], "degC")
    lo, hi = comp["temperature_range_C"]
    quantity(doc, data, "lowest tested temperature", "temperature_range_C_min", lo, "degC")
    quantity(doc, data, "highest tested temperature", "temperature_range_C_max", hi, "degC")
    if comp.get("acceleration_limit_g") is not None:
        quantity(doc, data, "largest acceleration of the tested domain (g_n-based value x "
                 "9.80665 m/s^2)", "acceleration_limit_g", comp["acceleration_limit_g"], "g")
    lst = doc.el(data, "dcc:list", ref="compensationParameters")
    doc.text(lst, "dcc:name", "parameters (values at T0 and the slopes of each side of T0)")
    for p, u, v in zip(params, units, values):
        quantity(doc, lst, f"{p} ({unit_note(u)})", p, v, u)
    cov = doc.el(data, "dcc:list", ref="compensationCovariance")
    doc.text(cov, "dcc:name", "covariance matrix of the parameters' standard uncertainties, "
             "row by row (unit of an element: the product of its parameters' units, SI)")
    for i, row in enumerate(comp.get("covariance") or []):
        line = doc.el(cov, "dcc:list")
        doc.text(line, "dcc:name", f"row {params[i]}")
        for j, x in enumerate(row):
            covariance_quantity(doc, line, params[i], params[j], units[i], units[j], x)
    mt = doc.el(data, "dcc:list", ref="compensationModelTerm")
    doc.text(mt, "dcc:name", "standard uncertainty added for model inadequacy, per parameter")
    for p, u, x in zip(params, units, comp.get("model_term") or []):
        quantity(doc, mt, p, p, x, u)
    h = comp.get("hysteresis_in_use") or {}
    if h.get("u_g") is not None:
        quantity(doc, data, "standard uncertainty of the bias from the temperature hysteresis "
                 f"in use ({h.get('basis', '')})", "hysteresis_in_use_u_g", h["u_g"], "g",
                 ref="compensationHysteresis")


def covariance_quantity(doc, parent, pi, pj, ui, uj, x):
    """One covariance element, label ``cov(pi,pj)``, in the SI product unit.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    parent : lxml.etree._Element
        Element the new one is appended to.
    pi, pj : str
        Parameter keys of the row and the column.
    ui, uj : str
        Their results.json units.
    x : dict
        One ``conformity`` entry of results.json.
    """
    dsi, n = product_unit(ui, uj)
    q = doc.el(parent, "dcc:quantity")
    doc.text(q, "dcc:name", f"cov({pi}, {pj})")
    r = doc.el(q, "si:real")
    doc.el(r, "si:label", f"cov({pi},{pj})")
    doc.el(r, "si:value", number(to_si(x, n)))
    doc.el(r, "si:unit", dsi)


def metadata(doc, mr, res):
    """``measurementMetaData``: each quality flag (refType ``accelcal_qualityFlag``, its
    code as the name) and the conformity of each characteristic.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    mr : lxml.etree._Element
        ``measurementResult``.
    res : dict
        results.json of the certificate.
    """
    flags = res.get("quality_flags") or []
    conf = res.get("conformity") or []
    if not flags and not conf:
        return
    md = doc.el(mr, "dcc:measurementMetaData")
    for f in flags:
        m = doc.el(md, "dcc:metaData", ref="qualityFlag")
        where = f" ({f['file']}" + (f", line {f['line']}" if f.get("line") else "") + ")" \
            if f.get("file") else ""
        doc.rich(m, "dcc:declaration", f["code"], f["message"] + where)
    for x in conf:
        characteristic(doc, md, x)


def characteristic(doc, md, x):
    """The conformity of one characteristic: requirement, verdict, value with U.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    md : lxml.etree._Element
        ``measurementMetaData``.
    x : dict
        One ``conformity`` entry of results.json.
    """
    from .dcc_parts import CONFORMITY

    m = doc.el(md, "dcc:metaData", ref="conformity")
    words = [f"verdict: {x['verdict']}"]
    if x.get("requirement"):
        words.append(f"requirement: {x['requirement']}")
    if x.get("conditions"):
        words.append(f"conditions: {x['conditions']}")
    if x.get("reason"):
        words.append(f"reason: {x['reason']}")
    if x.get("note"):
        words.append(f"note: {x['note']}")
    doc.rich(m, "dcc:declaration", x["characteristic"], "; ".join(words))
    if x["verdict"] in CONFORMITY:
        doc.el(m, "dcc:conformity", CONFORMITY[x["verdict"]])
    val, unit = x.get("value"), x.get("unit") or ""
    if isinstance(val, (int, float)) and not isinstance(val, bool) and _writable(unit):
        unc = None
        if x.get("U") is not None and x.get("k") is not None and x.get("coverage_probability"):
            unc = {"U": x["U"], "k": x["k"], "p": x["coverage_probability"]}
        quantity(doc, doc.el(m, "dcc:data"), f"{x['characteristic']} ({unit_note(unit)})",
                 x["characteristic"], val, unit, unc)


def _writable(unit):
    try:
        dsi_unit(unit)
        return True
    except ValueError:
        return False
