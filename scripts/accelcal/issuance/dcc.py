"""The Digital Calibration Certificate: ``certificate.dcc.xml`` (PTB DCC 3.1.2, D-SI 2.1.0).

Written from the same results.json dict as the PDF (:func:`build`), by lxml element
building only: every string from lot.yaml or the archive is text or an attribute value
of an element, escaped by lxml, never pasted into markup.  The XML is byte-identical
for the same statement (no clock, no environment; the order of every list is that of
results.json).  docs/certificates.md, "Digital Calibration Certificate", maps each
part to results.json and the PDF.

Layout (the schema's element order)::

    digitalCalibrationCertificate  schemaVersion="3.1.2"
      administrativeData
        dccSoftware  coreData  items  calibrationLaboratory  respPersons  customer
        statements        (conformity and decision rule, traceability, issue date,
                           signature status, units)
      measurementResults/measurementResult
        name  usedMethods  usedSoftware  measuringEquipments  influenceConditions
        results           (every coefficient; the compensation block when present)
        measurementMetaData   (quality flags, conformity of each characteristic)

Our own meanings are marked with ``refType`` values ``accelcal_<name>`` (the schema's
hook for machine-readable semantics): ``accelcal_K1`` on the result of coefficient K1,
``accelcal_qualityFlag`` ... (docs/certificates.md lists them).
"""
from __future__ import annotations

from lxml import etree

from . import dcc_contacts
from .dcc_units import coverage_factor, dsi_unit, number, probability, product_unit, to_si

DCC_NS = "https://ptb.de/dcc"
SI_NS = "https://ptb.de/si"
XSI_NS = "http://www.w3.org/2001/XMLSchema-instance"
SCHEMA_VERSION = "3.1.2"
DSI_VERSION = "2.1.0"
SCHEMA_LOCATION = f"{DCC_NS} https://ptb.de/dcc/v{SCHEMA_VERSION}/dcc.xsd"
FILE_NAME = "certificate.dcc.xml"
REF = "accelcal_"
NSMAP = {"dcc": DCC_NS, "si": SI_NS, "xsi": XSI_NS}
_NS = {"dcc": DCC_NS, "si": SI_NS}


_CLARK = {}


def _q(tag):
    """Clark name of ``dcc:x`` / ``si:x`` (kept: ~10,000 elements a document)."""
    q = _CLARK.get(tag)
    if q is None:
        prefix, _, local = tag.partition(":")
        q = _CLARK[tag] = "{%s}%s" % (_NS[prefix], local)
    return q


class _Doc:
    """Element building with the certificate's language."""

    def __init__(self, lang):
        self.lang = lang

    def el(self, parent, tag, text=None, ref=None, **attrs):
        """A child element; ``text`` is set as text (lxml escapes it)."""
        e = etree.SubElement(parent, _q(tag))
        if ref is not None:
            e.set("refType", REF + ref)
        for k, v in attrs.items():
            e.set(k, v)
        if text is not None:
            e.text = str(text)
        return e

    def text(self, parent, tag, *contents, ref=None):
        """A ``textType`` / ``richContentType`` element: one ``content`` per string."""
        e = self.el(parent, tag, ref=ref)
        for c in contents:
            self.el(e, "dcc:content", c, lang=self.lang)
        return e

    def rich(self, parent, tag, name, *contents, ref=None):
        """A ``richContentType`` with a ``name`` and contents."""
        e = self.el(parent, tag, ref=ref)
        self.text(e, "dcc:name", name)
        for c in contents:
            self.el(e, "dcc:content", c, lang=self.lang)
        return e


# ----------------------------------------------------------------------------- quantities
def real(doc, parent, label, value, unit, unc=None):
    """An ``si:real``: label, value and unit (results.json unit, converted to SI).

    Parameters
    ----------
    label : str
        results.json key of the value.
    value : float
        In ``unit``.
    unit : str
        results.json unit (``mA/g``, ``g``, ``degC`` ...): :func:`dcc_units.dsi_unit`.
    unc : dict, optional
        ``{"U", "k", "p"}`` (expanded uncertainty) or ``{"u", "low", "high", "p"}``
        (coverage interval), in ``unit``.

    Returns
    -------
    lxml.etree._Element
        The ``si:real``.
    """
    dsi, n = dsi_unit(unit)
    r = doc.el(parent, "si:real")
    doc.el(r, "si:label", label)
    doc.el(r, "si:value", number(to_si(value, n)))
    doc.el(r, "si:unit", dsi)
    if unc and "U" in unc:
        x = doc.el(r, "si:expandedUnc")
        doc.el(x, "si:uncertainty", number(to_si(unc["U"], n)))
        doc.el(x, "si:coverageFactor", coverage_factor(unc["k"]))
        doc.el(x, "si:coverageProbability", probability(unc["p"]))
    elif unc:
        x = doc.el(r, "si:coverageInterval")
        doc.el(x, "si:standardUnc", number(to_si(unc["u"], n)))
        doc.el(x, "si:intervalMin", number(to_si(unc["low"], n)))
        doc.el(x, "si:intervalMax", number(to_si(unc["high"], n)))
        doc.el(x, "si:coverageProbability", probability(unc["p"]))
    return r


def quantity(doc, parent, name, label, value, unit, unc=None, ref=None):
    """A ``dcc:quantity`` holding :func:`real` (or ``noQuantity`` when value is None).

    Parameters
    ----------
    doc : _Doc
        The element builder (language of the texts).
    parent : lxml.etree._Element
        Element the new one is appended to.
    name : str
        Human-readable name of the quantity.
    label : str
        results.json key of the value.
    value : float or None
        In ``unit``; None: ``noQuantity``.
    unit : str
        results.json unit (``mA/g``, ``g``, ``degC``, ``1`` ...).
    unc : dict, optional
        As :func:`real`.
    ref : str, optional
        ``refType`` suffix (``accelcal_<ref>``).

    Returns
    -------
    lxml.etree._Element
        The ``dcc:quantity``.
    """
    q = doc.el(parent, "dcc:quantity", ref=ref)
    doc.text(q, "dcc:name", name)
    if value is None:
        doc.text(q, "dcc:noQuantity", "not determined")
    else:
        real(doc, q, label, value, unit, unc)
    return q


def unit_note(unit):
    """Words on how a results.json unit is written in the DCC (the names say so).

    Parameters
    ----------
    unit : str
        results.json unit (``mA/g``, ``g``, ``degC``, ``1`` ...).

    Returns
    -------
    str
    """
    dsi, n = dsi_unit(unit)
    if n == 0:
        return f"results.json unit {unit}; here {dsi}"
    return (f"results.json unit {unit} (g = g_n); here in SI, {dsi}: value x g_n^{n} with "
            "g_n = 9.80665 m/s^2 exactly")


def coefficient_uncertainty(e, res, key):
    """The ``unc`` of :func:`real` for a results.json coefficient entry (or None).

    A numeric ``U`` gives the expanded uncertainty with its ``k`` and coverage
    probability; a null ``U`` with ``coverage_interval`` gives the interval with the
    standard uncertainty ``u`` (the entry's, else the budget's).

    Parameters
    ----------
    e : dict
        results.json coefficient entry.
    res : dict
        results.json of the certificate.
    key : str
        Coefficient key.

    Returns
    -------
    dict or None
        ``unc`` of :func:`real` (``u_derived`` true where u is not in results.json).
    """
    budget = res.get("uncertainty_budget") or {}
    p = e.get("coverage_probability", budget.get("coverage_probability"))
    if e.get("U") is not None and e.get("k") is not None and p is not None:
        return {"U": e["U"], "k": e["k"], "p": p}
    iv = e.get("coverage_interval")
    if e.get("U") is not None or not iv or None in iv or p is None:
        return None
    u = e.get("u")
    if u is None:
        u = ((budget.get("coefficients") or {}).get(key) or {}).get("u")
    if u is None:
        # the D-SI interval requires a standard uncertainty; results.json states none for
        # a chi-square interval: that of a normal distribution of the same central width
        return {"u": interval_u(iv[0], iv[1], p), "low": iv[0], "high": iv[1], "p": p,
                "u_derived": True}
    return {"u": u, "low": iv[0], "high": iv[1], "p": p}


#: how the standard uncertainty of an interval without one is written (the DCC says so)
DERIVED_U = ("standardUnc is not stated in results.json for this interval: it is "
             "(intervalMax - intervalMin) / (2 z), z the standard normal quantile of "
             "(1 + coverageProbability) / 2; the coverage interval is the statement")


def interval_u(low, high, p):
    """(high - low) / (2 z_p): the standard uncertainty of a normal distribution whose
    central interval of probability ``p`` is as wide as [low, high] (same unit).

    Parameters
    ----------
    low, high : float
        Ends of the coverage interval (any unit; u in the same).
    p : float
        Coverage probability.

    Returns
    -------
    float
    """
    from statistics import NormalDist

    return (float(high) - float(low)) / (2.0 * NormalDist().inv_cdf((1.0 + float(p)) / 2.0))


# ----------------------------------------------------------------------------- the document
def build(res, meta, cfg, previous=None, content_sha256=None):
    """The DCC of one certificate, as bytes (UTF-8, XML declaration, indented).

    Parameters
    ----------
    res : dict
        The results.json of the certificate (with ``certificate_id``, ``revision``,
        ``supersedes``), the same dict whose bytes are written and embedded.
    meta : dict
        lot.yaml of the lot (its serial entry among ``serials``).
    cfg : dict
        Pipeline configuration (``laboratory``, ``dcc``, ``decision_rule``,
        ``certificate``).
    previous : dict, optional
        ``{"certificate_id", "pdf_sha256"}`` of the certificate this one replaces
        (the register's entry of ``res["supersedes"]``); required when it is set.
    content_sha256 : str, optional
        :func:`accelcal.issuance.register.content_sha256` of ``res`` when the caller has it.

    Returns
    -------
    bytes

    Raises
    ------
    accelcal.issuance.dcc_contacts.DccConfigError
        The configuration lacks what the DCC requires (for this lot's customer); the
        message names the config key.
    """
    from . import dcc_parts

    who = dcc_contacts.contacts(meta, cfg)
    if res.get("supersedes") and (previous or {}).get("certificate_id") != res["supersedes"]:
        raise ValueError(f"{res['certificate_id']} replaces {res['supersedes']}: its register "
                         "entry (pdf_sha256) is needed for previousReport")
    doc = _Doc(who["language"])
    root = etree.Element(_q("dcc:digitalCalibrationCertificate"), nsmap=NSMAP)
    root.set("schemaVersion", SCHEMA_VERSION)
    root.set("{%s}schemaLocation" % XSI_NS, SCHEMA_LOCATION)
    if content_sha256 is None:
        from .register import content_sha256 as _content_sha256

        content_sha256 = _content_sha256(res)
    dcc_parts.administrative(doc, root, res, meta, cfg, who, previous, content_sha256)
    dcc_parts.measurement(doc, root, res, meta, cfg)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def check(meta, cfg):
    """Raise :class:`accelcal.issuance.dcc_contacts.DccConfigError` when the DCC cannot be complete
    for this lot and configuration (before a serial is processed: the message names the
    config key).

    Parameters
    ----------
    meta : dict
        lot.yaml of the lot.
    cfg : dict
        Pipeline configuration.
    """
    dcc_contacts.contacts(meta, cfg)


__all__ = ["build", "check", "real", "quantity", "unit_note", "product_unit", "FILE_NAME",
           "SCHEMA_VERSION", "DSI_VERSION"]
