"""Issue 23, item 1: every lot.yaml the schema accepts renders a certificate.

Property-based (hypothesis): lot.yaml variants over every optional field of the format
(the older ``acceleration_setting_g`` and the newer ``head_angle_arcsec`` head forms and
both, with and without ``voltmeter_pct_of_reading``, every optional stand field, each
stated calibration present or missing, values over the schema's whole ranges) are
written as files, loaded by the real loader, evaluated on one measured serial and
rendered through the real certificate template (HTML in-process; two PDFs).  Each must
render, name every assumed limit, flag it, and give a results.json of the contract.
"""
import copy
import json
import re

import jsonschema
import pytest
import yaml
from _contracts import spec_schema_with_additions
from _shared import suite_config
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.archive import stated_calibrations as sc
from accelcal.issuance import cert_pdf, cert_render, cert_signing, issued_json, report
from accelcal.run.job_files import json_bytes
from accelcal.run.serial import evaluate, measure

ROOT = __file__.rsplit("/tests/", 1)[0]
CFG = suite_config()
CFG["uncertainty"]["mc_draws"] = 200          # the budget's shape, not its digits, here
LOT = "LVAR-1"
SCHEMA = yaml.safe_load(open(ROOT + "/workflow/schemas/lot.schema.yaml"))
SU = SCHEMA["properties"]["stand"]["properties"]["uncertainty"]["properties"]


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    d = tmp_path_factory.mktemp("variants")
    simulate.write_lot(d, LOT, n_serials=1, seed=7,
                       stand={"launches_s": [300, 300, 600], "ramp": True})
    meta = lot_reader.load_lot(d / LOT)
    rec = measure(d / LOT, meta, meta["serials"][0], CFG)
    assert rec.results["coefficients"]["hT"]["value"] is not None   # hysteresis source on
    return {"meta": meta, "rec": rec, "dir": d}


def _range(key):
    """A value within the schema's range of stand.uncertainty.<key> (ends included)."""
    s = SU[key]
    lo = s.get("minimum", s.get("exclusiveMinimum", 0.0))
    return st.one_of(st.just(float(s["maximum"])), st.just(float(lo)) if "minimum" in s
                     else st.nothing(),
                     st.floats(lo, s["maximum"], allow_nan=False, exclude_min="minimum" not in s))


def _maybe(strategy):
    return st.one_of(st.none(), strategy)


OPTIONAL = ("voltmeter_pct_of_reading", "item_temperature_C", "fixture_alignment_rad",
            "sense_resistor_ohm", "sense_resistor_tempco_ppm_per_C",
            "voltmeter_linearity_pct_of_range", "resolution_V")


@st.composite
def stand_variants(draw):
    su = {k: draw(_range(k)) for k in ("voltmeter_pct_of_range", "voltmeter_range_V",
                                      "temperature_C", "level_arcsec")}
    head = draw(st.sampled_from(["acceleration_setting_g", "head_angle_arcsec", "both"]))
    for k in ("acceleration_setting_g", "head_angle_arcsec"):
        if head in (k, "both"):
            su[k] = draw(_range(k))
    for k in OPTIONAL:
        v = draw(_maybe(_range(k)))
        if v is not None:
            su[k] = v
    for k, s in (("sense_resistor_in_chamber", st.booleans()),
                 ("distribution", st.sampled_from(["rectangular", "normal"]))):
        v = draw(_maybe(s))
        if v is not None:
            su[k] = v
    extra = {"g_local_uncertainty_m_s2": draw(_maybe(st.floats(0, 0.01))),
             "certificates": draw(st.sampled_from(["all", "some", None])),
             "customer": draw(_maybe(st.sampled_from(["Navigation <Ltd>", "ÄÖ & Co"])))}
    return su, extra


def variant_text(meta, su, extra):
    """lot.yaml of the measured lot with ``stand.uncertainty`` = su and the extras."""
    m = {k: copy.deepcopy(v) for k, v in meta.items() if not k.startswith("_")}
    m["stand"]["uncertainty"] = su
    for k in ("g_local_uncertainty_m_s2", "calibration_certificates"):
        m["stand"].pop(k, None)
    if extra["g_local_uncertainty_m_s2"] is not None:
        m["stand"]["g_local_uncertainty_m_s2"] = extra["g_local_uncertainty_m_s2"]
    roles = [e["role"] for e in m["stand"]["equipment"]]
    if extra["certificates"] is not None:
        m["stand"]["calibration_certificates"] = [
            {"role": r, "id": f"CAL-{i}", "laboratory": "Lab"}
            for i, r in enumerate(roles if extra["certificates"] == "all" else roles[:1])]
    if extra["customer"] is not None:
        m["customer"] = extra["customer"]
    return yaml.safe_dump(m, sort_keys=False, allow_unicode=True)


def render(measured, text, tmp_path_factory, pdf=False):
    d = tmp_path_factory.mktemp("v") / LOT
    d.mkdir()
    (d / "lot.yaml").write_text(text)
    meta = lot_reader.load_lot(d)                 # accepted: the schema allows it
    ev = evaluate(measured["rec"], meta, CFG, "test", "0" * 64)
    res = issued_json.statement(ev.results, "0" * 64, cert_signing.signature_record(CFG))
    res = issued_json.with_ids(res, meta["lot"], meta["serials"][0]["serial"], 1, None)
    ctx = report.certificate_context(res, ev, meta, CFG)
    html = cert_render.render_certificate(ctx)
    out = {"meta": meta, "res": res, "ev": ev, "html": html}
    if pdf:
        out["pdf"] = report.certificate_pdf(res, ev, meta, CFG, json_bytes(res))
    return out


def plain(html):
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", html))


def check(out):
    meta, res, html = out["meta"], out["res"], plain(out["html"])
    jsonschema.validate(json.loads(json_bytes(res)),
                        spec_schema_with_additions("results.schema.json"))
    missing = sc.missing_fields(meta)
    flags = [f for f in res["quality_flags"] if f["code"] == "stand_limit_assumed"]
    assert sorted(f["message"].split(":")[0] for f in flags) == sorted(
        ".".join(sc.FIELDS[f]) for f in missing)
    assert ("Limits assumed" in html) == bool(missing)
    for f in missing:
        assert f in html, f
    su = meta["stand"]["uncertainty"]
    assert ("angle setting" in html) == ("head_angle_arcsec" in su)
    assert ("acceleration setting" in html) == ("head_angle_arcsec" not in su)
    # every coefficient of the solve got a finite U (or an interval), none silently dropped
    assert out["ev"].budget["missing"] == []
    assert "6 Uncertainty budget" in html


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow, HealthCheck.data_too_large])
@given(variant=stand_variants())
def test_every_accepted_lot_yaml_renders_a_certificate(measured, tmp_path_factory, variant):
    su, extra = variant
    check(render(measured, variant_text(measured["meta"], su, extra), tmp_path_factory))


def test_new_head_form_makes_a_pdf(measured, tmp_path_factory):
    """The documented new form (head_angle_arcsec without acceleration_setting_g, the
    issue's crash), with every stated calibration missing: a PDF whose text names the
    assumed limits (the older form's PDF: tests/test_certificate.py, the simulator's)."""
    form = "head_angle_arcsec"
    su = {"voltmeter_pct_of_reading": 0.0035, "voltmeter_pct_of_range": 0.0005,
          "voltmeter_range_V": 10, "temperature_C": 0.1, "level_arcsec": 2,
          form: 2.0}
    out = render(measured, variant_text(measured["meta"], su, {
        "g_local_uncertainty_m_s2": None, "certificates": None, "customer": None}),
        tmp_path_factory, pdf=True)
    check(out)
    text = re.sub(r"\s+", "", " ".join(cert_pdf.pdf_page_texts(out["pdf"])))
    assert "Limitsassumed" in text
    for f in sc.FIELDS:
        assert f in text, f
