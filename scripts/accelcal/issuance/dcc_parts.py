"""The two rings of the DCC that :func:`accelcal.issuance.dcc.build` writes: administrative data
and the measurement result (element order as in the PTB schema 3.1.2).

Every function takes the element builder (``doc``), the parent element and the same
results.json dict the PDF states; none formats a number itself (:mod:`accelcal.issuance.dcc_units`).
"""
from __future__ import annotations

from .dcc import coefficient_uncertainty, quantity, real, unit_note

#: The method as the certificate states it (templates/certificate.html.j2, section 1).
METHOD_TUMBLE = (
    "Static calibration by the 8-point tumble method in the Earth's gravity field: the item "
    "is turned on a dividing head in 45 degree steps (positions 1-9, position 9 = 360 "
    "degrees), forward and back stroke in every cycle; mount OA excites the pendulous axis "
    "a_p, mount PA the output axis a_o. The position means of each run are fitted by least "
    "squares to Y = K0 + K1*a_i + K2*a_i^2 + K3*a_i^3 + MO*a_p + MP*a_o + MiP*a_i*a_p with "
    "a_i = (g_local/g_n)*cos(theta), a_p (a_o) = (g_local/g_n)*sin(theta), theta = (J - 1)*45 "
    "degrees, accelerations in g_n = 9.80665 m/s^2 (closed forms as a cross-check).")
METHOD_PAPER = ("Metrological model of the navigation pendulous accelerometer and its static "
                "calibration by the testing rotating method in the terrestrial gravitational "
                "field (the paper of the method, AL-15).")
METHOD_TEMPERATURE = (
    "Values at the reference temperature T0 come from a continuous piecewise-linear model "
    "(separate slopes above and below T0) on the measured run temperatures; the slopes are "
    "the temperature coefficients (suffix 1: dT > 0, suffix 2: dT < 0).")
METHOD_CONVENTIONS = (
    "K1 is the least-squares coefficient of a_i in eq. 1 (K3*a_i^3 fitted separately); the "
    "output's first harmonic is K1*(1 + 3/4*k3*gamma^2), gamma = g_local/g_n. deltaO = MO/K1, "
    "deltaP = MP/K1 > 0: the output rises with +a_p (+a_o). k0 = K0/K1, k2 = K2/K1, "
    "k3 = K3/K1. A tumble in one plane cannot separate the cross-axis terms of IEEE Std "
    "1293: k0 contains Kpp*gamma^2, k2 -Kpp; deltaO, deltaP, deltaIP are separable.")
METHOD_RANDOM = ("Random components from the stroke scatter and the stability launches at T0 "
                 "(Student factor tP); drift over the stated horizon; Allan deviation.")
TRACEABILITY = ("Traceable to the SI through the calibrations of the measuring equipment of "
                "the test stand, each within its calibration interval on the date of test, and "
                "through the value of local gravity g_local at the stand.")
UNITS = ("Quantities in SI units written in D-SI {v}. results.json states accelerations in "
         "g_n; a value whose results.json unit holds g to the power n is written here "
         "multiplied by g_n^n, g_n = 9.80665 m/s^2 exactly (one double-precision "
         "multiplication of the results.json value by the double 9.80665^n); temperature "
         "coefficients per degC are per kelvin.")


# ----------------------------------------------------------------------------- ring 1
def administrative(doc, root, res, meta, cfg, who, previous, content_sha):
    """``administrativeData``: software, core data, item, laboratory, persons, customer,
    statements.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    root : lxml.etree._Element
        The ``digitalCalibrationCertificate`` element.
    res : dict
        results.json of the certificate.
    meta : dict
        lot.yaml of the lot.
    cfg : dict
        Pipeline configuration.
    who : dict
        :func:`accelcal.issuance.dcc_contacts.contacts` result.
    previous : dict or None
        ``{"certificate_id", "pdf_sha256"}`` of the replaced certificate.
    content_sha : str
        sha256 of the statement (:func:`accelcal.issuance.register.content_sha256`).
    """
    from .dcc import DSI_VERSION

    a = doc.el(root, "dcc:administrativeData")
    software(doc, doc.el(a, "dcc:dccSoftware"), res)
    core_data(doc, a, res, meta, who, previous, content_sha)
    items(doc, a, res, meta, who)
    lab = doc.el(a, "dcc:calibrationLaboratory")
    if who["laboratory"]["code"]:
        doc.el(lab, "dcc:calibrationLaboratoryCode", who["laboratory"]["code"])
    contact(doc, lab, "dcc:contact", who["laboratory"])
    persons(doc, a, res, meta, cfg)
    contact(doc, a, "dcc:customer", who["customer"])
    statements(doc, a, res, meta, cfg, DSI_VERSION)


def software(doc, parent, res):
    """One ``software``: accelcal and its version (the issuing one).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    parent : lxml.etree._Element
        Element the new one is appended to.
    res : dict
        results.json of the certificate.
    """
    s = doc.el(parent, "dcc:software", ref="software")
    doc.text(s, "dcc:name", "accelcal (AL-15 calibration pipeline)")
    doc.el(s, "dcc:release", res["provenance"]["software_version"])
    doc.el(s, "dcc:type", "application")


def _ident(doc, parent, issuer, value, name, ref=None):
    i = doc.el(parent, "dcc:identification", ref=ref)
    doc.el(i, "dcc:issuer", issuer)
    doc.el(i, "dcc:value", value)
    doc.text(i, "dcc:name", name)
    return i


def core_data(doc, a, res, meta, who, previous, content_sha):
    """``coreData``: country, languages, the certificate id, its revision, dates, place,
    and ``previousReport`` (the replaced certificate, by its PDF's sha256).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    a : lxml.etree._Element
        ``administrativeData``.
    res : dict
        results.json of the certificate.
    meta : dict
        lot.yaml of the lot.
    who : dict
        :func:`accelcal.issuance.dcc_contacts.contacts` result.
    previous : dict or None
        ``{"certificate_id", "pdf_sha256"}`` of the replaced certificate.
    content_sha : str
        sha256 of the statement (:func:`accelcal.issuance.register.content_sha256`).
    """
    c = doc.el(a, "dcc:coreData")
    doc.el(c, "dcc:countryCodeISO3166_1", who["country_code"])
    doc.el(c, "dcc:usedLangCodeISO639_1", who["language"])
    doc.el(c, "dcc:mandatoryLangCodeISO639_1", who["language"])
    doc.el(c, "dcc:uniqueIdentifier", res["certificate_id"])
    ids = doc.el(c, "dcc:identifications")
    _ident(doc, ids, "calibrationLaboratory", res["certificate_id"], "certificate number",
           ref="certificateId")
    _ident(doc, ids, "calibrationLaboratory", str(res["revision"]), "revision",
           ref="revision")
    _ident(doc, ids, "calibrationLaboratory", content_sha,
           "sha256 of the statement (results.json without its identifiers; the register's "
           "content_sha256)", ref="contentSha256")
    if res.get("supersedes"):
        _ident(doc, ids, "calibrationLaboratory", res["supersedes"],
               "replaces certificate (withdrawn)", ref="supersedes")
    doc.el(c, "dcc:beginPerformanceDate", meta["test_date"])
    doc.el(c, "dcc:endPerformanceDate", meta["test_date"])
    doc.el(c, "dcc:performanceLocation", "laboratory")
    if res.get("supersedes"):
        p = doc.el(c, "dcc:previousReport")
        doc.text(p, "dcc:referral", f"certificate {res['supersedes']}, replaced by this one "
                 "and withdrawn (ISO/IEC 17025 7.8.8)")
        doc.el(p, "dcc:referralID", previous["certificate_id"])
        doc.el(p, "dcc:procedure", "SHA-256 of the replaced certificate.pdf as entered in the "
                                   "laboratory's register (pdf_sha256)")
        doc.el(p, "dcc:value", previous["pdf_sha256"])


def items(doc, a, res, meta, who):
    """``items``: the accelerometer (product, serial, lot, manufacturer, sense resistor).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    a : lxml.etree._Element
        ``administrativeData``.
    res : dict
        results.json of the certificate.
    meta : dict
        lot.yaml of the lot.
    who : dict
        :func:`accelcal.issuance.dcc_contacts.contacts` result.
    """
    entry = next((s for s in meta.get("serials", []) if s.get("serial") == res["serial"]), {})
    it = doc.el(doc.el(a, "dcc:items"), "dcc:item")
    doc.text(it, "dcc:name", f"{res['product']} pendulous navigation accelerometer")
    if entry.get("sense_resistor_ohm") is not None:
        doc.text(it, "dcc:description", "output: current, read as voltage across a "
                 f"{entry['sense_resistor_ohm']} ohm sense resistor")
    m = doc.el(it, "dcc:manufacturer")
    doc.text(m, "dcc:name", who["manufacturer"]["name"])
    if who["manufacturer"]["city"] or who["manufacturer"]["country_code"]:
        loc = doc.el(m, "dcc:location")
        if who["manufacturer"]["city"]:
            doc.el(loc, "dcc:city", who["manufacturer"]["city"])
        if who["manufacturer"]["country_code"]:
            doc.el(loc, "dcc:countryCode", who["manufacturer"]["country_code"])
    doc.el(it, "dcc:model", res["product"])
    ids = doc.el(it, "dcc:identifications")
    _ident(doc, ids, "manufacturer", res["serial"], "serial number", ref="serial")
    _ident(doc, ids, "manufacturer", res["lot"], "production lot", ref="lot")


def contact(doc, parent, tag, c):
    """A ``contactType``: name, e-mail, location (city, country, address).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    parent : lxml.etree._Element
        Element the new one is appended to.
    tag : str
        ``dcc:customer`` or ``dcc:contact``.
    c : dict
        Contact: ``name``, ``email``, ``city``, ``country_code`` (``address``).

    Returns
    -------
    lxml.etree._Element
    """
    e = doc.el(parent, tag)
    doc.text(e, "dcc:name", c["name"])
    doc.el(e, "dcc:eMail", c["email"])
    loc = doc.el(e, "dcc:location")
    doc.el(loc, "dcc:city", c["city"])
    doc.el(loc, "dcc:countryCode", c["country_code"])
    if c.get("address"):
        doc.text(loc, "dcc:further", c["address"])
    return e


def persons(doc, a, res, meta, cfg):
    """``respPersons``: the authoriser (main signer), the operator, and the holder of the
    signing key when the certificate is signed (from results.json ``signature``).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    a : lxml.etree._Element
        ``administrativeData``.
    res : dict
        results.json of the certificate.
    meta : dict
        lot.yaml of the lot.
    cfg : dict
        Pipeline configuration.
    """
    rp = doc.el(a, "dcc:respPersons")
    sig = res.get("signature") or {}
    signed = sig.get("status") == "signed"
    auth = (cfg.get("laboratory") or {}).get("authoriser") or {}
    p = doc.el(rp, "dcc:respPerson", id=REF_ID + "authoriser")
    doc.text(doc.el(p, "dcc:person"), "dcc:name", auth.get("name", ""))
    doc.el(p, "dcc:role", auth.get("role") or "authorised the certificate")
    doc.el(p, "dcc:mainSigner", "true")
    doc.el(p, "dcc:cryptElectronicSignature", "true" if signed else "false")
    p = doc.el(rp, "dcc:respPerson", id=REF_ID + "operator")
    doc.text(doc.el(p, "dcc:person"), "dcc:name", meta["operator"])
    doc.el(p, "dcc:role", "performed the calibration (operator)")
    if signed:
        p = doc.el(rp, "dcc:respPerson", id=REF_ID + "signingKey")
        doc.text(doc.el(p, "dcc:person"), "dcc:name", sig["signer"])
        doc.text(p, "dcc:description",
                 f"holder of the key of the {sig['level']} signature of certificate.pdf "
                 f"(which embeds this file): X.509 serial {sig['serial_number']}, issuer "
                 f"{sig['issuer']}, valid until {sig['not_after_utc']}, certificate sha256 "
                 f"{sig['certificate_sha256']}")
        doc.el(p, "dcc:role", "electronic signature (PAdES)")
        doc.el(p, "dcc:cryptElectronicSignature", "true")
        doc.el(p, "dcc:cryptElectronicTimeStamp", "true" if sig["level"].endswith("B-T")
               else "false")


#: ``id`` prefix of the responsible persons (their type has no refType; ids are unique)
REF_ID = "accelcal_"

#: results.json verdict -> the DCC's conformity word (none for inconclusive, partial,
#: not assessed: stated in words, no machine value of the schema fits them)
CONFORMITY = {"pass": "pass", "fail": "fail"}


def statements(doc, a, res, meta, cfg, dsi_version):
    """``statements``: conformity with the decision rule, traceability, date of issue,
    signature status, units.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    a : lxml.etree._Element
        ``administrativeData``.
    res : dict
        results.json of the certificate.
    meta : dict
        lot.yaml of the lot.
    cfg : dict
        Pipeline configuration.
    dsi_version : str
        D-SI version named in the units statement.
    """
    from .report import issue_date

    sts = doc.el(a, "dcc:statements")
    cs = res.get("conformity_statement") or {}
    if cs:
        s = doc.el(sts, "dcc:statement", ref="conformityStatement")
        doc.el(s, "dcc:convention", f"decision rule: {cs.get('decision_rule')}")
        if cs.get("decision_rule") == "guarded":
            doc.el(s, "dcc:norm", "ILAC-G8:09/2019")
        doc.rich(s, "dcc:declaration", "statement of conformity",
                 f"The item {cs.get('text', '')} (verdict: {cs.get('verdict')}).",
                 f"Decision rule: {cs.get('rule_text', '')}")
        if cs.get("verdict") in CONFORMITY:
            doc.el(s, "dcc:conformity", CONFORMITY[cs["verdict"]])
        if cs.get("guard_factor") is not None:
            quantity(doc, doc.el(s, "dcc:data"), "guard band w as a multiple of U",
                     "guard_factor", cs["guard_factor"], "1")
    s = doc.el(sts, "dcc:statement", ref="traceability")
    doc.el(s, "dcc:traceable", "true")
    doc.rich(s, "dcc:declaration", "metrological traceability", TRACEABILITY)
    s = doc.el(sts, "dcc:statement", ref="issueDate")
    doc.rich(s, "dcc:declaration", "date of issue", "Date of issue of the certificate.")
    doc.el(s, "dcc:date", issue_date(meta, cfg))
    sig = res.get("signature") or {}
    signed = sig.get("status") == "signed"
    s = doc.el(sts, "dcc:statement", ref="signature")
    doc.rich(s, "dcc:declaration", "signature",
             f"certificate.pdf, which embeds this file, is digitally signed ({sig.get('level')})"
             f" by {sig.get('signer')}; the signature covers this file." if signed else
             f"UNSIGNED DRAFT: {sig.get('reason') or 'not signed'}.")
    doc.el(s, "dcc:valid", "true" if signed else "false")
    s = doc.el(sts, "dcc:statement", ref="asFound")
    doc.rich(s, "dcc:declaration", "condition", "Results are as found; no adjustment of the "
             "item.")
    s = doc.el(sts, "dcc:statement", ref="units")
    doc.rich(s, "dcc:declaration", "units", UNITS.format(v=dsi_version))


# ----------------------------------------------------------------------------- ring 2
def measurement(doc, root, res, meta, cfg):
    """``measurementResults``: one result with methods, software, equipment, influence
    conditions, every coefficient and the metadata (flags, conformity).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    root : lxml.etree._Element
        The ``digitalCalibrationCertificate`` element.
    res : dict
        results.json of the certificate.
    meta : dict
        lot.yaml of the lot.
    cfg : dict
        Pipeline configuration.
    """
    from . import dcc_results

    mr = doc.el(doc.el(root, "dcc:measurementResults"), "dcc:measurementResult")
    doc.text(mr, "dcc:name", f"Static calibration of {res['product']} s/n {res['serial']} "
             f"(lot {res['lot']})")
    methods(doc, mr, res)
    software(doc, doc.el(mr, "dcc:usedSoftware"), res)
    equipment(doc, mr, meta)
    influence(doc, mr, res, meta)
    dcc_results.results(doc, mr, res)
    dcc_results.metadata(doc, mr, res)


def methods(doc, mr, res):
    """``usedMethods``: the tumble, the model of the paper, the temperature model, the
    conventions, the uncertainty evaluation.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    mr : lxml.etree._Element
        ``measurementResult``.
    res : dict
        results.json of the certificate.
    """
    um = doc.el(mr, "dcc:usedMethods")
    for ref, name, text in (("tumbleMethod", "8-point tumble method", METHOD_TUMBLE),
                            ("paperModel", "metrological model of the accelerometer",
                             METHOD_PAPER),
                            ("temperatureModel", "temperature model", METHOD_TEMPERATURE),
                            ("conventions", "model and conventions", METHOD_CONVENTIONS),
                            ("randomComponents", "random components", METHOD_RANDOM)):
        m = doc.el(um, "dcc:usedMethod", ref=ref)
        doc.text(m, "dcc:name", name)
        doc.text(m, "dcc:description", text)
    budget = res.get("uncertainty_budget") or {}
    m = doc.el(um, "dcc:usedMethod", ref="uncertaintyEvaluation")
    doc.text(m, "dcc:name", "evaluation of measurement uncertainty")
    doc.text(m, "dcc:description", budget.get("method", "see results.json"))
    doc.el(m, "dcc:norm", "JCGM 100:2008")
    doc.el(m, "dcc:norm", "JCGM 101:2008")


def equipment(doc, mr, meta):
    """``measuringEquipments``: the test stand's equipment, calibration due dates, and the
    calibration certificates lot.yaml states (``stand.calibration_certificates``).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    mr : lxml.etree._Element
        ``measurementResult``.
    meta : dict
        lot.yaml of the lot.
    """
    stand = meta.get("stand") or {}
    me = doc.el(mr, "dcc:measuringEquipments")
    doc.text(me, "dcc:name", f"test stand {stand.get('id', '')}")
    certs = {}
    for c in stand.get("calibration_certificates") or []:
        certs.setdefault(c.get("role"), []).append(c)
    roles = {e["role"] for e in stand.get("equipment") or []}
    other = [c for r, cs in certs.items() if r not in roles for c in cs]
    if other:     # a certificate of a role without equipment: stated for the stand
        ids = doc.el(me, "dcc:identifications")
        for c in other:
            _ident(doc, ids, "other", str(c.get("id", "")), _cert_words(c),
                   ref="calibrationCertificate")
    for e in stand.get("equipment") or []:
        q = doc.el(me, "dcc:measuringEquipment", ref="equipment")
        doc.text(q, "dcc:name", e["role"])
        d = doc.rich(q, "dcc:description", "calibration due (ISO 8601 date)",
                     str(e["calibration_due"]), ref="calibrationDue")
        for c in certs.get(e["role"], []):
            doc.el(d, "dcc:content", _cert_words(c), lang=doc.lang)
        doc.el(q, "dcc:model", e["model"])
        ids = doc.el(q, "dcc:identifications")
        _ident(doc, ids, "manufacturer", str(e["serial"]), "serial number")
        for c in certs.get(e["role"], []):
            _ident(doc, ids, "other", str(c.get("id", "")), _cert_words(c),
                   ref="calibrationCertificate")


def _cert_words(c):
    """'calibration certificate <id> (<role>) of <laboratory>' of a stated calibration."""
    lab = f" of {c['laboratory']}" if c.get("laboratory") else ""
    return f"calibration certificate {c.get('id', '')} ({c.get('role', '')}){lab}"


def influence(doc, mr, res, meta):
    """``influenceConditions``: g_local, T0, each run's setpoint with its measured
    temperature, the sense resistor.

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    mr : lxml.etree._Element
        ``measurementResult``.
    res : dict
        results.json of the certificate.
    meta : dict
        lot.yaml of the lot.
    """
    ic = doc.el(mr, "dcc:influenceConditions")
    c = doc.el(ic, "dcc:influenceCondition", ref="gLocal")
    doc.text(c, "dcc:name", "local gravity g_local at the stand")
    quantity(doc, doc.el(c, "dcc:data"), "g_local", "g_local_m_s2", res["g_local_m_s2"],
             "m/s^2")
    c = doc.el(ic, "dcc:influenceCondition", ref="referenceTemperature")
    doc.text(c, "dcc:name", "reference temperature T0 of the stated values")
    quantity(doc, doc.el(c, "dcc:data"), "T0", "reference_temperature_C",
             res["reference_temperature_C"], "degC")
    for r in res.get("per_temperature", []):
        c = doc.el(ic, "dcc:influenceCondition", ref="runTemperature")
        doc.text(c, "dcc:name", f"run: mount {r['mount']}, setpoint {r['setpoint_C']:+d} degC")
        data = doc.el(c, "dcc:data")
        quantity(doc, data, "chamber setpoint", "setpoint_C", float(r["setpoint_C"]), "degC")
        quantity(doc, data, "measured temperature of the run", "temperature_C",
                 r["temperature_C"], "degC")
    entry = next((s for s in meta.get("serials", []) if s.get("serial") == res["serial"]), {})
    if entry.get("sense_resistor_ohm") is not None:
        c = doc.el(ic, "dcc:influenceCondition", ref="senseResistor")
        doc.text(c, "dcc:name", "sense resistor of the output current (lot.yaml)")
        quantity(doc, doc.el(c, "dcc:data"), "sense resistor", "sense_resistor_ohm",
                 float(entry["sense_resistor_ohm"]), "ohm")


__all__ = ["administrative", "measurement", "real", "coefficient_uncertainty", "unit_note"]
