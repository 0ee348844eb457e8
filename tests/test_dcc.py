"""Issue 25: the Digital Calibration Certificate (certificate.dcc.xml, PTB DCC 3.1.2 with
D-SI 2.1.0) beside and inside every certificate.pdf.

One serial of a simulated lot through the real chunk runner (module fixture).  The
rules below are written down here from the PTB schema (element order, the D-SI number
patterns, identifiers), not taken from accelcal.dcc; the XSDs themselves are never in
the repository: the schema-validation test runs when ACCELCAL_DCC_XSD_DIR (default
/var/cache/accelcal-dcc-xsd) holds dcc.xsd 3.1.2 and SI_Format.xsd 2.1.0
(docs/certificates.md says where they come from).
"""
import copy
import hashlib
import json
import os
import re
import statistics
import time
from pathlib import Path

import pytest
import yaml
from _shared import suite_config
from lxml import etree

from accelcal import simulate
from accelcal.issuance import cert_pdf, dcc, dcc_contacts, register
from accelcal.run import issue_job, job_files

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}
D, S = "https://ptb.de/dcc", "https://ptb.de/si"
NS = {"dcc": D, "si": S}
G_N = 9.80665
# dsiunits 3.1.3 warns of a deprecated "\per" on every parse, whether the string has one
pytestmark = pytest.mark.filterwarnings("ignore:The dsi string contains the token")
XSD_DIR = Path(os.environ.get("ACCELCAL_DCC_XSD_DIR", "/var/cache/accelcal-dcc-xsd"))

# D-SI 2.1.0 number formats (SI_Format.xsd decimalType, uncertaintyValueType, kValueType,
# probabilityValueType), our own expressions of those rules over the whole text: a signed
# decimal with optional exponent; the same without minus; a factor >= 1 without exponent
# or leading zero; a probability 0 ... 1 without exponent
DECIMAL = re.compile(r"\A[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?\Z")
UNCERTAINTY = re.compile(r"\A\+?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?\Z")
K_VALUE = re.compile(r"\A\+?[1-9]\d*(\.\d*)?\Z")
PROBABILITY = re.compile(r"\A\+?(0|0\.\d*|1|1\.0*)\Z")

# required children in order (dcc.xsd 3.1.2, sequences; administrativeData is an xs:all)
ROOT_ORDER = ["administrativeData", "measurementResults"]
ADMIN_REQUIRED = {"dccSoftware", "coreData", "items", "calibrationLaboratory", "respPersons",
                  "customer"}
CORE_ORDER = ["countryCodeISO3166_1", "usedLangCodeISO639_1", "mandatoryLangCodeISO639_1",
              "uniqueIdentifier", "identifications", "receiptDate", "beginPerformanceDate",
              "endPerformanceDate", "performanceLocation", "previousReport"]
CORE_REQUIRED = {"countryCodeISO3166_1", "usedLangCodeISO639_1", "mandatoryLangCodeISO639_1",
                 "uniqueIdentifier", "beginPerformanceDate", "endPerformanceDate",
                 "performanceLocation"}
RESULT_ORDER = ["name", "description", "usedMethods", "usedSoftware", "measuringEquipments",
                "influenceConditions", "results", "measurementMetaData"]
ITEM_ORDER = ["name", "equipmentClass", "description", "installedSoftwares", "manufacturer",
              "model", "identifications"]
CONTACT_ORDER = ["name", "eMail", "phone", "fax", "location", "descriptionData"]
REAL_ORDER = ["label", "value", "unit", "dateTime", "expandedUnc", "coverageInterval"]
EXPANDED_ORDER = ["uncertainty", "coverageFactor", "coverageProbability", "distribution"]
INTERVAL_ORDER = ["standardUnc", "intervalMin", "intervalMax", "coverageProbability",
                  "distribution"]


def load_cfg():
    return suite_config()


@pytest.fixture(scope="module")
def issued(tmp_path_factory):
    base = tmp_path_factory.mktemp("dcc")
    arch = base / "archive"
    truths = simulate.write_lot(arch, "LX-1", n_serials=1, seed=25, stand=FAST_STAND)
    cfg = load_cfg()
    out = base / "results" / "LX-1"
    t0 = time.perf_counter()
    issue_job.run_chunk(arch / "LX-1", out, list(truths), cfg, base / "status.json")
    wall = time.perf_counter() - t0
    (s,) = truths
    d = out / s
    meta = yaml.safe_load((arch / "LX-1" / "lot.yaml").read_text())
    meta["test_date"] = str(meta["test_date"])
    for e in meta["stand"]["equipment"]:
        e["calibration_due"] = str(e["calibration_due"])
    return {"cfg": cfg, "base": base, "out": out, "serial": s, "wall_s": wall, "meta": meta,
            "xml": (d / "certificate.dcc.xml").read_bytes(),
            "pdf": (d / "certificate.pdf").read_bytes(),
            "res_bytes": (d / "results.json").read_bytes(),
            "res": json.loads((d / "results.json").read_bytes())}


def local(e):
    return etree.QName(e).localname


def children(e):
    return [local(c) for c in e if isinstance(c.tag, str)]


def in_order(names, order):
    """``names`` use only elements of ``order``, in that order (repeats allowed)."""
    idx = [order.index(n) for n in names]
    return idx == sorted(idx)


def g_power(unit):
    """Power of g (g_n) in a results.json unit: 'mA/g^2' -> -2, 'g/degC' -> 1."""
    num, _, den = unit.partition("/")
    n = 0
    for part, sign in ((num, 1), (den, -1)):
        for t in filter(None, part.split("*")):
            name, _, exp = t.partition("^")
            if name == "g":
                n += sign * int(exp or 1)
    return n


def si(x, unit):
    """results.json value -> the DCC's SI value, as the DCC states the conversion."""
    n = g_power(unit)
    return x if n == 0 else x * G_N ** n


# --- the file and the PDF ---------------------------------------------------------------------

def test_dcc_is_beside_and_attached_as_alternative_with_results_json_kept(issued):
    att = cert_pdf.pdf_attachments(issued["pdf"])
    assert att["certificate.dcc.xml"] == (issued["xml"], "Alternative")
    assert att["results.json"] == (issued["res_bytes"], "Data")
    assert cert_pdf.pdf_catalog_af(issued["pdf"]) == ["results.json", "certificate.dcc.xml"]
    assert cert_pdf.pdfa_identification(issued["pdf"]) == ("3", "B")


def test_rebuilt_from_the_same_statement_byte_identical(issued):
    again = dcc.build(issued["res"], issued["meta"], issued["cfg"])
    assert again == issued["xml"]
    assert dcc.build(copy.deepcopy(issued["res"]), issued["meta"], issued["cfg"]) == again


def test_cost_is_within_five_percent_of_the_serial(issued):
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        dcc.build(issued["res"], issued["meta"], issued["cfg"])
        times.append(time.perf_counter() - t0)
    assert statistics.median(times) <= 0.05 * issued["wall_s"], (times, issued["wall_s"])


# --- rules derived from the schema ------------------------------------------------------------

def test_root_version_and_required_elements_in_schema_order(issued):
    root = etree.fromstring(issued["xml"])
    assert etree.QName(root) == etree.QName(D, "digitalCalibrationCertificate")
    assert root.get("schemaVersion") == "3.1.2"
    assert children(root) == ROOT_ORDER
    admin = root.find("dcc:administrativeData", NS)
    names = children(admin)
    assert ADMIN_REQUIRED <= set(names) and len(names) == len(set(names))
    core = admin.find("dcc:coreData", NS)
    assert in_order(children(core), CORE_ORDER) and CORE_REQUIRED <= set(children(core))
    (item,) = admin.findall("dcc:items/dcc:item", NS)
    assert in_order(children(item), ITEM_ORDER)
    assert {"name", "manufacturer", "identifications"} <= set(children(item))
    for c in (admin.find("dcc:calibrationLaboratory/dcc:contact", NS),
              admin.find("dcc:customer", NS)):
        assert in_order(children(c), CONTACT_ORDER)
        assert {"name", "eMail", "location"} <= set(children(c))
    (mr,) = root.findall("dcc:measurementResults/dcc:measurementResult", NS)
    assert in_order(children(mr), RESULT_ORDER) and {"name", "results"} <= set(children(mr))
    for text in root.iter(f"{{{D}}}name", f"{{{D}}}declaration", f"{{{D}}}description"):
        assert children(text) and set(children(text)) <= {"name", "content"}


def test_identifiers_dates_and_codes(issued):
    root, res, meta = etree.fromstring(issued["xml"]), issued["res"], issued["meta"]
    core = root.find("dcc:administrativeData/dcc:coreData", NS)
    assert core.findtext("dcc:uniqueIdentifier", namespaces=NS) == res["certificate_id"]
    ids = {i.get("refType"): i.findtext("dcc:value", namespaces=NS)
           for i in core.iterfind("dcc:identifications/dcc:identification", NS)}
    assert ids["accelcal_revision"] == str(res["revision"]) == "1"
    assert ids["accelcal_contentSha256"] == register.content_sha256(res)
    assert core.find("dcc:previousReport", NS) is None           # revision 1 replaces nothing
    assert re.fullmatch(r"[A-Z]{2}", core.findtext("dcc:countryCodeISO3166_1", namespaces=NS))
    assert re.fullmatch(r"[a-z]{2}", core.findtext("dcc:usedLangCodeISO639_1", namespaces=NS))
    assert core.findtext("dcc:beginPerformanceDate", namespaces=NS) == meta["test_date"]
    item = root.find("dcc:administrativeData/dcc:items/dcc:item", NS)
    got = {i.get("refType"): i.findtext("dcc:value", namespaces=NS)
           for i in item.iterfind("dcc:identifications/dcc:identification", NS)}
    assert got == {"accelcal_serial": res["serial"], "accelcal_lot": res["lot"]}
    assert item.findtext("dcc:model", namespaces=NS) == "AL-15"
    ops = [p.findtext("dcc:person/dcc:name/dcc:content", namespaces=NS)
           for p in root.iterfind(".//dcc:respPerson", NS)]
    assert ops == [issued["cfg"]["laboratory"]["authoriser"]["name"], meta["operator"]]
    for e in root.iter():
        if isinstance(e.tag, str) and e.get("lang") is not None:
            assert re.fullmatch(r"[a-z]{2}", e.get("lang"))
    # xs:ID values unique
    ids = [e.get("id") for e in root.iter() if isinstance(e.tag, str) and e.get("id")]
    assert len(ids) == len(set(ids))


def test_every_dsi_number_has_the_dsi_format_and_every_unit_parses(issued):
    from dsi_unit import DsiUnit

    root = etree.fromstring(issued["xml"])
    reals = list(root.iter(f"{{{S}}}real"))
    assert len(reals) > sum(e["value"] is not None for e in issued["res"]["coefficients"].values())
    for r in reals:
        assert in_order(children(r), REAL_ORDER)
        assert DECIMAL.match(r.findtext("si:value", namespaces=NS))
        unit = DsiUnit(r.findtext("si:unit", namespaces=NS))
        assert unit.valid and not unit.warnings, r.findtext("si:unit", namespaces=NS)
        x = r.find("si:expandedUnc", NS)
        if x is not None:
            assert children(x) == EXPANDED_ORDER[:3]
            assert UNCERTAINTY.match(x.findtext("si:uncertainty", namespaces=NS))
            assert K_VALUE.match(x.findtext("si:coverageFactor", namespaces=NS))
            assert PROBABILITY.match(x.findtext("si:coverageProbability", namespaces=NS))
        x = r.find("si:coverageInterval", NS)
        if x is not None:
            assert children(x) == INTERVAL_ORDER[:4]
            assert UNCERTAINTY.match(x.findtext("si:standardUnc", namespaces=NS))
            for t in ("intervalMin", "intervalMax"):
                assert DECIMAL.match(x.findtext(f"si:{t}", namespaces=NS))
            assert PROBABILITY.match(x.findtext("si:coverageProbability", namespaces=NS))


@pytest.mark.parametrize("unit, base, scale", [
    ("mA", r"\ampere", 1e3), ("mA/g", r"\ampere\metre\tothe{-1}\second\tothe{2}", 1e3),
    ("mA/g^2", r"\ampere\metre\tothe{-2}\second\tothe{4}", 1e3),
    ("mA/g^3", r"\ampere\metre\tothe{-3}\second\tothe{6}", 1e3),
    ("g", r"\metre\second\tothe{-2}", 1.0), ("g/g^2", r"\metre\tothe{-1}\second\tothe{2}", 1.0),
    ("g/g^3", r"\metre\tothe{-2}\second\tothe{4}", 1.0), ("rad", r"\radian", 1.0),
    ("g/degC", r"\metre\second\tothe{-2}\kelvin\tothe{-1}", 1.0),
    ("ppm/degC", r"\kelvin\tothe{-1}", 1e6), ("rad/degC", r"\radian\kelvin\tothe{-1}", 1.0),
    ("g/h", r"\metre\second\tothe{-3}", 3600.0), ("ppm", r"\one", 1e6),
    ("m/s^2", r"\metre\second\tothe{-2}", 1.0)])
def test_each_results_unit_is_the_si_unit_of_the_converted_value(unit, base, scale):
    """dsiunits: the written unit is the SI dimension of (value in unit) x g_n^n."""
    from dsi_unit import DsiUnit

    from accelcal.issuance.dcc_units import dsi_unit

    dsi, n = dsi_unit(unit)
    assert n == g_power(unit)
    assert DsiUnit(dsi).is_scalable(DsiUnit(base))
    assert DsiUnit(dsi).get_scale_factor(DsiUnit(base)) == pytest.approx(scale)


def test_numbers_dsi_cannot_state_are_refused_and_the_others_round_trip():
    import math
    import random

    from accelcal.issuance import dcc_units

    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError):
            dcc_units.number(bad)
    for bad in (1.0000001, -0.1):
        with pytest.raises(ValueError):
            dcc_units.probability(bad)
    for bad in (0.99, math.nan, math.inf):
        with pytest.raises(ValueError):
            dcc_units.coverage_factor(bad)
    with pytest.raises(dcc_units.UnitError):
        dcc_units.dsi_unit("furlong/g")
    assert PROBABILITY.match(dcc_units.probability(1e-05))      # no exponent
    assert float(dcc_units.probability(1e-05)) == 1e-05
    rng = random.Random(25)
    for _ in range(2000):
        x = rng.uniform(-1, 1) * 10.0 ** rng.randint(-300, 300)
        t = dcc_units.number(x)
        assert DECIMAL.match(t) and float(t) == x


# --- the same statement as results.json, to the last bit --------------------------------------

def test_every_coefficient_reads_back_bit_exact(issued):
    res, root = issued["res"], etree.fromstring(issued["xml"])
    results = {r.get("refType"): r for r in root.iterfind(".//dcc:results/dcc:result", NS)}
    budget_p = res["uncertainty_budget"]["coverage_probability"]
    n_interval = 0
    for key, e in res["coefficients"].items():
        r = results.pop(f"accelcal_{key}")
        real = r.find(".//si:real", NS)
        if e["value"] is None:
            assert real is None and r.find(".//dcc:noQuantity", NS) is not None
            continue
        assert real.findtext("si:label", namespaces=NS) == key
        assert float(real.findtext("si:value", namespaces=NS)) == si(e["value"], e["unit"])
        p = e.get("coverage_probability", budget_p)
        if e["U"] is not None:
            x = real.find("si:expandedUnc", NS)
            assert float(x.findtext("si:uncertainty", namespaces=NS)) == si(e["U"], e["unit"])
            assert float(x.findtext("si:coverageFactor", namespaces=NS)) == e["k"]
            assert float(x.findtext("si:coverageProbability", namespaces=NS)) == p
        else:
            n_interval += 1
            x = real.find("si:coverageInterval", NS)
            lo, hi = e["coverage_interval"]
            assert float(x.findtext("si:intervalMin", namespaces=NS)) == si(lo, e["unit"])
            assert float(x.findtext("si:intervalMax", namespaces=NS)) == si(hi, e["unit"])
            assert float(x.findtext("si:coverageProbability", namespaces=NS)) == p
            u = float(x.findtext("si:standardUnc", namespaces=NS))
            z = statistics.NormalDist().inv_cdf((1 + p) / 2)
            assert u == pytest.approx((si(hi, e["unit"]) - si(lo, e["unit"])) / (2 * z),
                                      rel=1e-12)
        if g_power(e["unit"]):
            assert "9.80665 m/s^2" in r.findtext("dcc:name/dcc:content", namespaces=NS)
    assert n_interval >= 2                    # chi-square intervals (U null) are covered
    assert set(results) <= {"accelcal_compensation"}


def test_influence_conditions_are_the_runs_setpoints_and_temperatures(issued):
    res, root = issued["res"], etree.fromstring(issued["xml"])
    conds = root.findall(".//dcc:influenceConditions/dcc:influenceCondition", NS)
    runs = [c for c in conds if c.get("refType") == "accelcal_runTemperature"]
    assert len(runs) == len(res["per_temperature"])
    for c, r in zip(runs, res["per_temperature"]):
        vals = {x.findtext("si:label", namespaces=NS): float(x.findtext("si:value",
                                                                       namespaces=NS))
                for x in c.iter(f"{{{S}}}real")}
        assert vals == {"setpoint_C": r["setpoint_C"], "temperature_C": r["temperature_C"]}
        assert {x.findtext("si:unit", namespaces=NS) for x in c.iter(f"{{{S}}}real")} == {
            r"\degreecelsius"}
    g = next(c for c in conds if c.get("refType") == "accelcal_gLocal")
    assert float(g.findtext(".//si:value", namespaces=NS)) == res["g_local_m_s2"]


def test_equipment_with_due_dates_and_stated_calibration_certificates(issued):
    meta = copy.deepcopy(issued["meta"])
    meta["stand"]["calibration_certificates"] = [
        {"role": "voltmeter", "id": "DKD-K-12345 2026-0117", "laboratory": "Example DKD lab"},
        {"role": "level", "id": "L-77"}]                 # a role without equipment
    root = etree.fromstring(dcc.build(issued["res"], meta, issued["cfg"]))
    eq = root.findall(".//dcc:measuringEquipments/dcc:measuringEquipment", NS)
    assert [e.findtext("dcc:name/dcc:content", namespaces=NS) for e in eq] == [
        x["role"] for x in meta["stand"]["equipment"]]
    for e, x in zip(eq, meta["stand"]["equipment"]):
        due = e.find("dcc:description[@refType='accelcal_calibrationDue']", NS)
        assert due.findtext("dcc:content", namespaces=NS) == x["calibration_due"]
        assert e.findtext("dcc:model", namespaces=NS) == x["model"]
        certs = [i.findtext("dcc:value", namespaces=NS) for i in e.iterfind(
            ".//dcc:identification[@refType='accelcal_calibrationCertificate']", NS)]
        assert certs == (["DKD-K-12345 2026-0117"] if x["role"] == "voltmeter" else [])
    stand = root.find(".//dcc:measuringEquipments/dcc:identifications", NS)
    assert [i.findtext("dcc:value", namespaces=NS) for i in stand] == ["L-77"]
    if XSD_DIR.is_dir():
        assert_schema_valid(dcc.build(issued["res"], meta, issued["cfg"]))


def test_quality_flags_and_conformity_are_stated(issued):
    res, root = issued["res"], etree.fromstring(issued["xml"])
    flags = root.findall(".//dcc:metaData[@refType='accelcal_qualityFlag']", NS)
    assert [f.findtext("dcc:declaration/dcc:name/dcc:content", namespaces=NS)
            for f in flags] == [f["code"] for f in res["quality_flags"]]
    assert res["quality_flags"]                          # the fast stand flags something
    conf = root.findall(".//dcc:metaData[@refType='accelcal_conformity']", NS)
    assert len(conf) == len(res["conformity"])
    for c, x in zip(conf, res["conformity"]):
        assert c.findtext("dcc:declaration/dcc:name/dcc:content", namespaces=NS) == \
            x["characteristic"]
        want = {"pass": "pass", "fail": "fail"}.get(x["verdict"])
        assert c.findtext("dcc:conformity", namespaces=NS) == want
    st = root.find(".//dcc:statement[@refType='accelcal_conformityStatement']", NS)
    text = " ".join(t.text for t in st.iter(f"{{{D}}}content"))
    assert res["conformity_statement"]["rule_text"] in text
    assert res["conformity_statement"]["text"] in text
    sig = root.find(".//dcc:statement[@refType='accelcal_signature']", NS)
    assert sig.findtext("dcc:valid", namespaces=NS) == "false"      # an unsigned draft


# --- revisions, signature, compensation (built from the fixture's statement) ------------------

def test_previous_report_names_the_replaced_certificate_by_its_pdf_hash(issued):
    res = {**issued["res"], "certificate_id": "CAL/LX-1/X/R2", "revision": 2,
           "supersedes": "CAL/LX-1/X/R1"}
    with pytest.raises(ValueError, match="previousReport"):
        dcc.build(res, issued["meta"], issued["cfg"])
    prev = {"certificate_id": "CAL/LX-1/X/R1", "pdf_sha256": "ab" * 32}
    root = etree.fromstring(dcc.build(res, issued["meta"], issued["cfg"], prev))
    p = root.find(".//dcc:coreData/dcc:previousReport", NS)
    assert children(p) == ["referral", "referralID", "procedure", "value"]
    assert p.findtext("dcc:referralID", namespaces=NS) == "CAL/LX-1/X/R1"
    assert p.findtext("dcc:value", namespaces=NS) == "ab" * 32


def test_signed_statement_names_the_key_holder(issued):
    sig = {"status": "signed", "level": "PAdES B-T", "signer": "CN=O. Kovalenko,O=Lab",
           "issuer": "CN=CA", "serial_number": "1F", "not_after_utc": "2027-01-01T00:00:00Z",
           "certificate_sha256": "cd" * 32}
    xml = dcc.build({**issued["res"], "signature": sig}, issued["meta"], issued["cfg"])
    if XSD_DIR.is_dir():
        assert_schema_valid(xml)
    root = etree.fromstring(xml)
    key = root.find(".//dcc:respPerson[@id='accelcal_signingKey']", NS)
    assert key.findtext("dcc:person/dcc:name/dcc:content", namespaces=NS) == sig["signer"]
    assert key.findtext("dcc:cryptElectronicTimeStamp", namespaces=NS) == "true"
    assert root.findtext(".//dcc:statement[@refType='accelcal_signature']/dcc:valid",
                         namespaces=NS) == "true"


def with_compensation(res):
    """results.json with a compensation block of the shape of results-format.md."""
    co = res["coefficients"]
    params = [p for p in ("k0", "K1", "k2", "lambdaT1", "betaT1") if co[p]["value"] is not None]
    u = [co[p]["U"] / co[p]["k"] for p in params]
    cov = [[u[i] * u[j] * (1.0 if i == j else 0.25) for j in range(len(params))]
           for i in range(len(params))]
    return {**res, "compensation": {
        "model": "I_mA = K1*(k0 + a_i + ...)", "reference_temperature_C": 20.0,
        "temperature_range_C": [-40.0, 80.0], "acceleration_limit_g": 1.2,
        "parameters": params, "units": [co[p]["unit"] for p in params],
        "values": [co[p]["value"] for p in params], "covariance": cov,
        "model_term": [0.0, 0.0, 1e-6, 0.0, 0.0][:len(params)],
        "hysteresis_in_use": {"u_g": 2e-6, "basis": "rectangular"}}}


def test_compensation_block_when_results_have_one(issued):
    plain = {k: v for k, v in issued["res"].items() if k != "compensation"}
    assert b"accelcal_compensation" not in dcc.build(plain, issued["meta"], issued["cfg"])
    res = with_compensation(plain)
    comp = res["compensation"]
    root = etree.fromstring(dcc.build(res, issued["meta"], issued["cfg"]))
    r = root.find(".//dcc:result[@refType='accelcal_compensation']", NS)
    assert r.findtext(".//dcc:text/dcc:content", namespaces=NS) == comp["model"]
    params = r.find(".//dcc:list[@refType='accelcal_compensationParameters']", NS)
    got = [(x.findtext("si:label", namespaces=NS), float(x.findtext("si:value", namespaces=NS)))
           for x in params.iter(f"{{{S}}}real")]
    assert got == [(p, si(v, u)) for p, v, u in zip(comp["parameters"], comp["values"],
                                                    comp["units"])]
    rows = r.findall(".//dcc:list[@refType='accelcal_compensationCovariance']/dcc:list", NS)
    assert len(rows) == len(comp["parameters"])
    for i, row in enumerate(rows):
        for j, x in enumerate(row.iter(f"{{{S}}}real")):
            ui, uj = comp["units"][i], comp["units"][j]
            n = g_power(ui) + g_power(uj)
            want = comp["covariance"][i][j] * G_N ** n if n else comp["covariance"][i][j]
            assert float(x.findtext("si:value", namespaces=NS)) == want
    if XSD_DIR.is_dir():
        assert_schema_valid(dcc.build(res, issued["meta"], issued["cfg"]))


# --- configuration ----------------------------------------------------------------------------

@pytest.mark.parametrize("path, key", [
    (("dcc", "country_code"), "dcc.country_code"), (("dcc", "language"), "dcc.language"),
    (("dcc", "laboratory", "email"), "dcc.laboratory.email"),
    (("dcc", "customer"), "dcc.customer"), (("dcc", "manufacturer"), "dcc.manufacturer.name"),
    (("dcc",), "config dcc is not set")])
def test_missing_config_key_is_named(issued, path, key):
    cfg = copy.deepcopy(issued["cfg"])
    d = cfg
    for p in path[:-1]:
        d = d[p]
    del d[path[-1]]
    with pytest.raises(dcc_contacts.DccConfigError, match=re.escape(key)):
        dcc.build(issued["res"], issued["meta"], cfg)


def test_bad_codes_and_an_unlisted_customer_are_named(issued):
    cfg = copy.deepcopy(issued["cfg"])
    cfg["dcc"]["country_code"] = "Ukraine"
    with pytest.raises(dcc_contacts.DccConfigError, match="dcc.country_code 'Ukraine'"):
        dcc.check(issued["meta"], cfg)
    meta = {**issued["meta"], "customer": "ACME Navigation"}
    with pytest.raises(dcc_contacts.DccConfigError, match="customer 'ACME Navigation' has no "
                       "contact in config dcc.customers"):
        dcc.check(meta, issued["cfg"])
    cfg = copy.deepcopy(issued["cfg"])
    cfg["dcc"]["customers"] = {"ACME Navigation": {"email": "q@acme.example.org",
                                                   "city": "Odesa", "country_code": "UA"}}
    root = etree.fromstring(dcc.build(issued["res"], meta, cfg))
    c = root.find(".//dcc:administrativeData/dcc:customer", NS)
    assert c.findtext("dcc:name/dcc:content", namespaces=NS) == "ACME Navigation"
    assert c.findtext("dcc:eMail", namespaces=NS) == "q@acme.example.org"


def test_config_schema_requires_the_dcc_keys():
    import jsonschema

    schema = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())
    cfg = load_cfg()
    jsonschema.validate(cfg, schema)
    for bad in ({"country_code": "ua"}, {"language": "eng"}, {"laboratory": {"city": "K"}}):
        c = copy.deepcopy(cfg)
        c["dcc"].update(bad)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(c, schema)


def test_missing_config_fails_the_job_and_withdraws_nothing(issued, tmp_path):
    """A configuration gap is the installation's fault: the chunk fails loudly; the issued
    certificate stays current and untouched (a rejection would withdraw it)."""
    cfg = copy.deepcopy(issued["cfg"])
    del cfg["dcc"]["laboratory"]["email"]
    arch = issued["base"] / "archive"
    before = (issued["out"] / issued["serial"] / "certificate.pdf").read_bytes()
    cfg["batch"] = {**cfg.get("batch", {}), "reuse_unchanged": False}
    with pytest.raises(job_files.SoftwareFault, match="dcc.laboratory.email"):
        issue_job.run_chunk(arch / "LX-1", issued["out"], [issued["serial"]], cfg,
                         tmp_path / "status.json")
    assert (issued["out"] / issued["serial"] / "certificate.pdf").read_bytes() == before
    with register.open_register(issued["cfg"], issued["out"]) as r:
        assert not r.current("LX-1", issued["serial"])["withdrawn_utc"]


# --- register ---------------------------------------------------------------------------------

def test_register_holds_the_dcc_hash_and_verify_checks_inside_and_beside(issued, tmp_path):
    d = issued["out"] / issued["serial"]
    with register.open_register(issued["cfg"], issued["out"]) as r:
        e = r.current("LX-1", issued["serial"])
        assert e["dcc_sha256"] == hashlib.sha256(issued["xml"]).hexdigest()
        v = r.verify_pdf(d / "certificate.pdf")
        assert v["ok"], v["checks"]
        assert {c["check"] for c in v["checks"]} >= {"DCC embedded", "DCC file"}
        copy_dir = tmp_path / "copy"
        copy_dir.mkdir()
        (copy_dir / "certificate.pdf").write_bytes(issued["pdf"])
        (copy_dir / "certificate.dcc.xml").write_bytes(issued["xml"].replace(b"UA", b"DE", 1))
        v = r.verify_pdf(copy_dir / "certificate.pdf")
        bad = [c["check"] for c in v["checks"] if not c["ok"]]
        assert not v["ok"] and bad == ["DCC file"]
        (copy_dir / "certificate.dcc.xml").unlink()
        assert [c["check"] for c in r.verify_pdf(copy_dir / "certificate.pdf")["checks"]
                if not c["ok"]] == ["DCC file"]


def test_old_register_gains_the_column_and_reads_read_only_before(tmp_path):
    import sqlite3

    p = tmp_path / "old.sqlite"
    with register.Register(p) as r:
        r.record("L", "S", 1, register.certificate_id("L", "S", 1), "c" * 64, "p" * 64,
                 "2026-12-01", None, "0.1.0")
    db = sqlite3.connect(p)
    db.execute("ALTER TABLE certificates DROP COLUMN dcc_sha256")     # as an older version
    # a schema-3 register (before the DCC column): its migrations and version say so
    db.execute("DELETE FROM schema_migrations WHERE version >= 4")
    db.execute("UPDATE register_info SET value = '3' WHERE name = 'schema_version'")
    db.commit()
    db.close()
    with register.Register(p, readonly=True) as r:                   # a chunk job's view
        assert r.current("L", "S")["dcc_sha256"] == ""
    with register.Register(p) as r:                                  # the issue job migrates
        assert r.current("L", "S")["dcc_sha256"] == ""
        r.record("L", "S", 2, register.certificate_id("L", "S", 2), "d" * 64, "q" * 64,
                 "2026-12-02", register.certificate_id("L", "S", 1), "0.1.0", dcc_sha="e" * 64)
        assert r.current("L", "S")["dcc_sha256"] == "e" * 64


# --- the PTB schemas, where they are on this machine ------------------------------------------

def assert_schema_valid(xml):

    schema = _schema()
    errors = list(schema.iter_errors(etree.fromstring(xml)))
    assert not errors, [f"{e.path}: {e.reason}" for e in errors[:5]]


_SCHEMA = []


def _schema():
    import xmlschema

    if not _SCHEMA:
        # dcc.xsd imports the D-SI by its URL: mapped to the local copy, nothing fetched
        _SCHEMA.append(xmlschema.XMLSchema(
            str(XSD_DIR / "dcc.xsd"), allow="local",
            locations=[(S, str(XSD_DIR / "SI_Format.xsd"))]))
    return _SCHEMA[0]


@pytest.mark.skipif(not (XSD_DIR / "dcc.xsd").is_file(),
                    reason=f"PTB XSDs not in {XSD_DIR} (ACCELCAL_DCC_XSD_DIR)")
def test_valid_against_the_ptb_schemas(issued):
    schema = _schema()
    assert schema.version == "3.1.2"
    assert [x.version for x in schema.maps.namespaces[S]] == ["2.1.0"]
    assert_schema_valid(issued["xml"])
    prev = {"certificate_id": "CAL/LX-1/X/R1", "pdf_sha256": "ab" * 32}
    res = {**issued["res"], "revision": 2, "supersedes": "CAL/LX-1/X/R1"}
    assert_schema_valid(dcc.build(res, issued["meta"], issued["cfg"], prev))
    # control: the validator does reject a DCC that breaks the schema
    broken = issued["xml"].replace(b"<dcc:countryCodeISO3166_1>", b"<dcc:countryCodeISO3166_1>X")
    with pytest.raises(AssertionError):
        assert_schema_valid(broken)
