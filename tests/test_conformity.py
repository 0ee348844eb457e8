"""Conformity decisions (issue 4): ILAC-G8 guarded acceptance with w = U, and the limits."""
import copy

import pytest
from _shared import suite_config

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.run import job_files
from accelcal.run.serial import evaluate, measure
from accelcal.science.record import SerialRecord
from accelcal.uncertainty import conformity

ROOT = __file__.rsplit("/tests/", 1)[0]
CFG = suite_config()
GUARDED = {"name": "guarded", "guard_factor": 1.0}
SIMPLE = {"name": "simple"}


# ------------------------------------------------------------------------------------
# the decision rule near a limit (values chosen exact in binary)
# ------------------------------------------------------------------------------------

@pytest.mark.parametrize("value,verdict", [
    (80.0, "pass"),
    (90.0, "pass"),            # inside by exactly U: pass ("by at least U")
    (90.5, "inconclusive"),    # inside, but by less than U
    (100.0, "inconclusive"),   # on the limit
    (109.5, "inconclusive"),   # outside by less than U
    (110.0, "inconclusive"),   # outside by exactly U: not yet "more than U"
    (110.5, "fail"),
])
def test_upper_limit_guarded(value, verdict):
    assert conformity.decide(value, 10.0, None, 100.0, GUARDED) == verdict


@pytest.mark.parametrize("value,verdict", [
    (1.3125, "pass"), (1.25, "inconclusive"), (1.1875, "inconclusive"), (1.125, "fail"),
    (1.4375, "pass"), (1.4875, "inconclusive"), (1.5625, "inconclusive"), (1.625, "fail"),
])
def test_two_sided_limit_guarded(value, verdict):
    """K1 within 1.2..1.5 mA/g with U = 0.0625 mA/g: both sides are guarded."""
    assert conformity.decide(value, 0.0625, 1.2, 1.5, GUARDED) == verdict


@pytest.mark.parametrize("value,verdict", [
    (99.5, "pass"), (100.0, "pass"), (100.5, "fail"),
])
def test_simple_acceptance_has_no_guard_band(value, verdict):
    assert conformity.decide(value, 10.0, None, 100.0, SIMPLE) == verdict


def test_guard_factor_scales_the_band():
    half = {"name": "guarded", "guard_factor": 0.5}
    assert conformity.decide(95.0, 10.0, None, 100.0, half) == "pass"
    assert conformity.decide(96.0, 10.0, None, 100.0, half) == "inconclusive"
    assert conformity.decide(106.0, 10.0, None, 100.0, half) == "fail"


def test_no_uncertainty_means_no_guarded_decision():
    assert conformity.decide(10.0, None, None, 100.0, GUARDED) == "inconclusive"
    assert conformity.decide(10.0, None, None, 100.0, SIMPLE) == "pass"


def _cfg(limits, rule=GUARDED):
    return {"limits": limits, "decision_rule": {**rule, "statement": "test rule"}}


def test_absolute_limits_and_entries():
    coeffs = {"lambdaT1": {"value": -45.0, "unit": "g/degC", "U": 10.0, "k": 2.0},
              "lambdaT2": {"value": -35.0, "unit": "g/degC", "U": 10.0, "k": 2.0},
              "betaT1": {"value": -515.0, "unit": "ppm/degC", "U": 10.0, "k": 2.0},
              "deltaP": {"value": None, "unit": "rad", "U": None, "k": None,
                         "reason": "mount PA not tested"}}
    cfg = _cfg([{"characteristic": "lambdaT1", "abs": True, "max": 50.0},
                {"characteristic": "lambdaT2", "abs": True, "max": 50.0},
                {"characteristic": "betaT1", "abs": True, "max": 500.0},
                {"characteristic": "deltaP", "abs": True, "max": 0.002}])
    conf = conformity.judge(coeffs, SerialRecord(), cfg)
    by = {c["characteristic"]: c for c in conf}
    assert by["lambdaT1"]["verdict"] == "inconclusive"   # |-45| within U of 50
    assert by["lambdaT2"]["verdict"] == "pass"
    assert by["betaT1"]["verdict"] == "fail"             # |-515| beyond 500 + U
    # null: "not assessed", with its reason, never a pass (issue 11)
    assert by["deltaP"]["verdict"] == "not assessed" and by["deltaP"]["value"] is None
    assert by["deltaP"]["reason"] == "mount PA not tested"
    na = conformity.not_assessed(coeffs, cfg)
    assert na == [{"characteristic": "deltaP", "reason": "mount PA not tested",
                   "required": False}]
    e = by["lambdaT1"]
    assert e["value"] == -45.0 and e["U"] == 10.0 and e["limit"] == 50.0  # signed value kept
    assert e["abs"] is True and e["margin"] == 5.0 and e["guard_band"] == 10.0
    assert e["requirement"] == "|lambdaT1| <= 50 g/degC"


def test_range_limit_entry_has_both_ends():
    coeffs = {"K1": {"value": 1.3, "unit": "mA/g", "U": 1e-4, "k": 2.0}}
    conf = conformity.judge(coeffs, SerialRecord(),
                            _cfg([{"characteristic": "K1", "min": 1.2, "max": 1.5}]))
    assert conf[0]["limit"] == [1.2, 1.5] and conf[0]["verdict"] == "pass"


def _runs(spec):
    return [{"mount": m, "setpoint_C": sp, "temperature_C": sp + 0.2} for m, sps in spec.items()
            for sp in sps]


@pytest.mark.parametrize("spec,verdict", [
    ({"OA": [-40, 20, 80], "PA": [-40, 20, 80]}, "pass"),
    ({"OA": [-40, -10, 20, 50, 80]}, "pass"),
    ({"OA": [-40, 20, 60]}, "fail"),                       # does not reach +80
    ({"OA": [-40, 20, 80], "PA": [-20, 20, 80]}, "fail"),  # a tested mount misses -40
])
def test_operating_range_is_a_characteristic(spec, verdict):
    lim = {"characteristic": "operating_range_C", "covers": [-40, 80]}
    conf = conformity.judge({}, SerialRecord(runs=tuple(_runs(spec))), _cfg([lim]))
    assert len(conf) == 1 and conf[0]["characteristic"] == "operating_range_C"
    assert conf[0]["verdict"] == verdict and conf[0]["limit"] == [-40.0, 80.0]


def test_overall_verdict():
    P, F, I = ({"verdict": v} for v in ("pass", "fail", "inconclusive"))
    N = {"verdict": "not assessed", "required": False}
    R = {"verdict": "not assessed", "required": True}
    assert conformity.overall([P, P]) == "pass"
    assert conformity.overall([P, I]) == "inconclusive"
    assert conformity.overall([I, F, P]) == "fail"
    # a characteristic not assessed: no plain pass
    assert conformity.overall([P, N]) == "partial"
    assert conformity.overall([P, R]) == "inconclusive"      # required
    assert conformity.overall([P, N, I]) == "inconclusive"
    assert conformity.overall([F, N]) == "fail"


def test_statement_names_what_was_not_assessed():
    coeffs = {"K1": {"value": 1.3, "unit": "mA/g", "U": 1e-4, "k": 2.0},
              "deltaP": {"value": None, "unit": "rad", "U": None, "k": None,
                         "reason": "mount PA not tested"}}
    for required, verdict in ((False, "partial"), (True, "inconclusive")):
        cfg = _cfg([{"characteristic": "K1", "min": 1.2, "max": 1.5},
                    {"characteristic": "deltaP", "abs": True, "max": 0.002,
                     "required": required}])
        res = {"coefficients": coeffs, "conformity": conformity.judge(coeffs, SerialRecord(), cfg)}
        st = conformity.statement(res, cfg)
        assert st["verdict"] == verdict
        assert st["covers"] == ["K1"]
        assert "not assessed: deltaP" in st["text"]
        if not required:
            assert st["text"] == ("conforms for the assessed characteristics; "
                                  "not assessed: deltaP")
        assert st["required_not_assessed"] == (["deltaP"] if required else [])


@pytest.mark.parametrize("iv,verdict", [
    ((20.0, 90.0), "pass"),          # upper end inside the limit
    ((20.0, 100.0), "pass"),         # on it
    ((20.0, 100.5), "inconclusive"),  # value inside, upper end outside
    ((99.0, 130.0), "inconclusive"),
    ((100.5, 130.0), "fail"),        # the whole interval outside
])
def test_asymmetric_interval_decided_on_its_ends(iv, verdict):
    """A random component with U null and a chi-square interval: the upper end decides."""
    coeffs = {"k1": {"value": 0.5 * (iv[0] + iv[1]), "unit": "ppm", "U": None, "k": None,
                     "coverage_interval": list(iv), "coverage_probability": 0.9545}}
    conf = conformity.judge(coeffs, SerialRecord(), _cfg([{"characteristic": "k1", "max": 100}]))
    assert conf[0]["verdict"] == verdict
    assert conf[0]["decided_on"] == "coverage_interval"
    # the value alone would pass the simple rule wherever it is inside
    assert conformity.decide_interval(iv, None, 100.0, SIMPLE, 50.0) == "pass"


def test_drift_extrapolated_gives_k0D_no_pass():
    coeffs = {"k0D": {"value": 1e-5, "unit": "g", "U": 1e-6, "k": 2.0}}
    cfg = _cfg([{"characteristic": "k0D", "max": 5e-5}])
    assert conformity.judge(coeffs, SerialRecord(), cfg)[0]["verdict"] == "pass"
    out = SerialRecord(quality_flags=({"code": "drift_extrapolated", "message": "",
                                       "file": None, "line": None},))
    e = conformity.judge(coeffs, out, cfg)[0]
    assert e["verdict"] == "inconclusive" and "drift_extrapolated" in e["note"]
    coeffs["k0D"]["value"] = 1e-4                       # a fail stays a fail
    assert conformity.judge(coeffs, out, cfg)[0]["verdict"] == "fail"


def test_k0_over_the_tested_range_from_its_model():
    tm = {"k0": {"value_at_T0": 3e-3, "slope_above": 4e-5, "slope_below": -1e-5}}
    runs = [{"mount": "OA", "setpoint_C": sp, "temperature_C": T}
            for sp, T in ((-40, -40.5), (20, 20.25), (80, 79.5))]
    out = SerialRecord(tmodels=tm, runs=tuple(runs), results={"reference_temperature_C": 20.0})
    r = conformity.k0_over_range(out)
    assert r["range_C"] == [-40.5, 79.5]
    # hinge: 3e-3 + 4e-5 * 59.5 at the warm end, 3e-3 + (-1e-5) * (-60.5) at the cold end
    assert r["max_g"] == pytest.approx(3e-3 + 4e-5 * 59.5, rel=1e-12)
    assert r["min_g"] == pytest.approx(3e-3, rel=1e-12)
    coeffs = {"k0": {"value": 3e-3, "unit": "g", "U": 1e-4, "k": 2.0}}
    e = conformity.judge(coeffs, out, _cfg([{"characteristic": "k0", "abs": True,
                                              "max": 5e-3}]))[0]
    assert e["conditions"] == "at T0 = 20 degC" and e["over_tested_range"] == r
    assert e["verdict"] == "pass"      # the limit applies at T0 (5.38 mg at +79.5 degC)


def test_config_limits_are_the_products():
    """The AL-15 data of the paper (issue 4) in config units: g, ppm, rad, mA/g, degC."""
    lims = {x["characteristic"]: x for x in CFG["limits"]}
    expect = {"k0": (True, None, 5e-3), "k0L": (False, None, 50e-6), "k0D": (False, None, 50e-6),
              "lambdaT1": (True, None, 50e-6), "lambdaT2": (True, None, 50e-6),
              "K1": (False, 1.2, 1.5), "k1": (False, None, 100.0),
              "betaT1": (True, None, 500.0), "betaT2": (True, None, 500.0),
              "deltaO": (True, None, 2000e-6), "deltaP": (True, None, 2000e-6)}
    for key, (ab, lo, hi) in expect.items():
        lim = lims[key]
        assert bool(lim.get("abs", False)) == ab, key
        assert lim.get("min") == lo and lim.get("max") == pytest.approx(hi, rel=1e-12), key
    assert lims["operating_range_C"]["covers"] == [-40, 80]
    assert CFG["random"]["horizon_h"] == 6.0  # k0D is the drift over 6 h
    assert CFG["decision_rule"]["name"] == "guarded"
    assert CFG["decision_rule"]["guard_factor"] == 1.0


# ------------------------------------------------------------------------------------
# end to end: a simulated serial with a characteristic placed near its limit
# ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def near_limit(tmp_path_factory):
    """Three serials with betaT1 = 490, 500 and 510 ppm/degC (U ~ 1.5 ppm/degC)."""
    d = tmp_path_factory.mktemp("conf")
    stand = {"launches_s": [300, 300, 300], "ramp": False}
    out = {}
    for i, beta in enumerate((490.0, 500.0, 510.0)):
        tr = {"betaT1_ppm_per_degC": beta}
        simulate.write_lot(d, f"LC{i}", n_serials=1, seed=70 + i, truth=tr, stand=stand,
                           spread=False)
        meta = lot_reader.load_lot(d / f"LC{i}")
        o = measure(d / f"LC{i}", meta, meta["serials"][0], CFG)
        res = evaluate(o, meta, CFG, "test", "0" * 64).results
        out[beta] = res
    return out


def test_verdicts_near_a_limit_end_to_end(near_limit):
    def verdict(res, key):
        return next(c for c in res["conformity"] if c["characteristic"] == key)

    ok, edge, bad = near_limit[490.0], near_limit[500.0], near_limit[510.0]
    U = verdict(edge, "betaT1")["U"]
    assert 0 < U < 5  # the temperature slope is known to a few ppm/degC
    assert verdict(ok, "betaT1")["verdict"] == "pass"        # 10 ppm/degC inside >> U
    assert verdict(bad, "betaT1")["verdict"] == "fail"       # 10 ppm/degC outside >> U
    # on the limit: neither conformity nor non-conformity is demonstrated (P ~ 95 %),
    # and a false "pass" is what the guard band exists to prevent
    assert verdict(edge, "betaT1")["verdict"] != "pass"
    e = verdict(edge, "betaT1")
    assert abs(e["value"] - 500.0) < 2 * U
    for res in near_limit.values():
        st = res["conformity_statement"]
        assert st["verdict"] == conformity.overall(res["conformity"])
        assert "operating_range_C" in st["covers"]
        assert set(st["covers"]) | {x["characteristic"] for x in st["not_assessed"]} == \
            {x["characteristic"] for x in CFG["limits"]}
    assert bad["conformity_statement"]["verdict"] == "fail"
    assert "betaT1" in bad["conformity_statement"]["failed"]


def test_lot_summary_counts_verdicts_and_yield():
    from accelcal.issuance import summary_page

    rows = [{"serial": f"S{i}", "status": "accepted", "verdict": v, "key": {}}
            for i, v in enumerate(["pass", "pass", "fail", "inconclusive"])]
    rows.append({"serial": "S9", "status": "rejected", "reasons": []})
    html = summary_page.summary_html({"lot": "L", "meta": {}, "rows": rows, "rejected": [],
                                "warnings": [], "keys": [], "lot_error": None}, CFG)
    assert "pass" in html and "fail" in html and "inconclusive" in html
    assert "40.0 %" in html  # yield: 2 pass of 5 serials listed (the rejected one counts)


def test_lot_summary_counts_flags_and_partial():
    import re

    from accelcal.issuance import summary_page

    rows = [{"serial": "S1", "status": "accepted", "verdict": "partial", "key": {},
             "flags": ["settling", "settling", "temperature_model_unchecked"]},
            {"serial": "S2", "status": "accepted", "verdict": "pass", "key": {},
             "flags": ["temperature_model_unchecked"]},
            {"serial": "S3", "status": "accepted", "verdict": "pass", "key": {}}]
    html = summary_page.summary_html({"lot": "L", "meta": {}, "rows": rows, "rejected": [],
                                "warnings": [], "keys": [], "lot_error": None}, CFG)
    # serials with each flag (a serial counts once per code), and the partial verdicts
    assert re.search(r"<code>settling</code></td><td class=\"num\">1<", html)
    assert re.search(r"<code>temperature_model_unchecked</code></td><td class=\"num\">2<", html)
    assert re.search(r"some not assessed\)</td><td class=\"num\">1<", html)
    assert "66.7 %" in html                     # partial is not a pass in the yield


def test_untested_mount_end_to_end_is_not_assessed_and_validates(tmp_path):
    """Mount PA not tested: deltaP 'not assessed', overall 'partial' (deltaP is not required),
    results.json valid against the schema with the documented additions, certificate says so."""
    import jsonschema
    from _contracts import spec_schema, spec_schema_with_additions

    from accelcal.issuance import cert_pdf, report

    stand = {"launches_s": [300, 300, 3 * 3600], "ramp": False, "mounts": ["OA"]}
    simulate.write_lot(tmp_path, "LNA", n_serials=1, seed=21, stand=stand)
    meta = lot_reader.load_lot(tmp_path / "LNA")
    s = meta["serials"][0]
    cfg = copy.deepcopy(CFG)
    cfg["uncertainty"]["mc_draws"] = 2000
    out = measure(tmp_path / "LNA", meta, s, cfg)
    out = evaluate(out, meta, cfg, "test", "0" * 64)
    res = copy.deepcopy(out.results)
    res["certificate_id"] = "CAL/LNA/X/R1"
    by = {c["characteristic"]: c for c in res["conformity"]}
    assert by["deltaP"]["verdict"] == "not assessed"
    assert all(c["verdict"] != "not assessed" for k, c in by.items() if k != "deltaP")
    st = res["conformity_statement"]
    if {c["verdict"] for c in res["conformity"]} <= {"pass", "not assessed"}:
        assert st["verdict"] == "partial"
    assert st["verdict"] != "pass"
    jsonschema.validate(res, spec_schema_with_additions("results.schema.json"))
    # the spec's schema has the verdict "not assessed" since its additions
    jsonschema.validate(res, spec_schema("results.schema.json"))
    # a required characteristic missing makes it inconclusive
    cfg2 = copy.deepcopy(cfg)
    next(x for x in cfg2["limits"] if x["characteristic"] == "deltaP")["required"] = True
    assert conformity.statement({**res, "conformity": conformity.judge(
        res["coefficients"], out, cfg2)}, cfg2)["verdict"] == "inconclusive"
    res.update(revision=1, supersedes=None)
    res["provenance"]["templates_sha256"] = "0" * 64
    pdf = report.certificate_pdf(res, out, meta, cfg, job_files.json_bytes(res))
    text = " ".join(" ".join(cert_pdf.pdf_page_texts(pdf)).split())
    assert "not assessed" in text and "deltaP (mount PA not tested)" in text
    if st["verdict"] == "partial":
        assert "CONFORMS FOR THE ASSESSED CHARACTERISTICS" in text
        assert "conforms for the assessed characteristics; not assessed: deltaP" in text
