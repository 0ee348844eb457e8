"""Conformity decisions (issue 4): ILAC-G8 guarded acceptance with w = U, and the limits."""
import copy

import pytest
import yaml

from accelcal import archive, conformity, pipeline, runner, simulate

ROOT = __file__.rsplit("/tests/", 1)[0]
CFG = yaml.safe_load(open(ROOT + "/config/config.yaml"))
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
    conf = conformity.judge(coeffs, {"runs": []}, cfg)
    by = {c["characteristic"]: c for c in conf}
    assert by["lambdaT1"]["verdict"] == "inconclusive"   # |-45| within U of 50
    assert by["lambdaT2"]["verdict"] == "pass"
    assert by["betaT1"]["verdict"] == "fail"             # |-515| beyond 500 + U
    assert "deltaP" not in by                             # null: not assessed ...
    na = conformity.not_assessed(coeffs, cfg)
    assert na == [{"characteristic": "deltaP", "reason": "mount PA not tested"}]  # ... said why
    e = by["lambdaT1"]
    assert e["value"] == -45.0 and e["U"] == 10.0 and e["limit"] == 50.0  # signed value kept
    assert e["abs"] is True and e["margin"] == 5.0 and e["guard_band"] == 10.0
    assert e["requirement"] == "|lambdaT1| <= 50 g/degC"


def test_range_limit_entry_has_both_ends():
    coeffs = {"K1": {"value": 1.3, "unit": "mA/g", "U": 1e-4, "k": 2.0}}
    conf = conformity.judge(coeffs, {"runs": []},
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
    conf = conformity.judge({}, {"runs": _runs(spec)}, _cfg([lim]))
    assert len(conf) == 1 and conf[0]["characteristic"] == "operating_range_C"
    assert conf[0]["verdict"] == verdict and conf[0]["limit"] == [-40.0, 80.0]


def test_overall_verdict():
    P, F, I = ({"verdict": v} for v in ("pass", "fail", "inconclusive"))
    assert conformity.overall([P, P]) == "pass"
    assert conformity.overall([P, I]) == "inconclusive"
    assert conformity.overall([I, F, P]) == "fail"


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
        meta = archive.load_lot(d / f"LC{i}")
        o = pipeline.process_serial(d / f"LC{i}", meta, meta["serials"][0], CFG)
        res = runner.finish_results(o, meta, CFG, meta["serials"][0], "test", "0" * 64)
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
    from accelcal import report

    rows = [{"serial": f"S{i}", "status": "accepted", "verdict": v, "key": {}}
            for i, v in enumerate(["pass", "pass", "fail", "inconclusive"])]
    rows.append({"serial": "S9", "status": "rejected", "reasons": []})
    html = report.summary_html({"lot": "L", "meta": {}, "rows": rows, "rejected": [],
                                "warnings": [], "keys": [], "lot_error": None}, CFG)
    assert "pass" in html and "fail" in html and "inconclusive" in html
    assert "40.0 %" in html  # yield: 2 pass of 5 serials listed (the rejected one counts)
