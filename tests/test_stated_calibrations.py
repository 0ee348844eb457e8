"""Issue 23, items 5 and 8: the stated calibrations enter the budget as they act, a missing
one is refused or assumed by the laboratory's policy (printed, flagged), and the
voltmeter's reading term per polarity and its non-linearity act on K0, K2, K3.

The sources are checked by injection: the archive's readings are changed the way the
physical error would change them (a resistor at the chamber temperature, a voltmeter
whose gain differs between polarities, a curved voltmeter), the real pipeline measures
the changed archive, and its shift must be what the source says the error does.
"""
import copy
import math
import shutil

import numpy as np
import pytest
import yaml
from _shared import suite_config

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.archive import stated_calibrations as sc
from accelcal.ingest.csv_tables import InputError
from accelcal.run import issue_job
from accelcal.run.serial import calibrate, measure
from accelcal.uncertainty import budget_sources as bsrc
from accelcal.uncertainty import mc_problem
from accelcal.uncertainty import propagation as prop

ROOT = __file__.rsplit("/tests/", 1)[0]
CFG = suite_config()
FAST_STAND = {"launches_s": [300, 300, 600], "ramp": False}
LOT = "LSC-1"


# ------------------------------------------------------------------------------------
# the archive, its measured record, and an editor of its readings
# ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("stated")
    simulate.write_lot(d / "arch", LOT, n_serials=1, seed=23, stand=FAST_STAND)
    meta = lot_reader.load_lot(d / "arch" / LOT)
    entry = meta["serials"][0]
    rec = measure(d / "arch" / LOT, meta, entry, CFG)
    P = mc_problem.Problem(rec.runs, rec.gamma, rec.R_ohm, rec.results["reference_temperature_C"])
    return {"dir": d, "meta": meta, "entry": entry, "rec": rec, "P": P}


def edited(base, name, volts):
    """A copy of the lot whose tumble readings are ``volts(V, temp_C)`` (overloads kept)."""
    src = base["dir"] / "arch" / LOT
    dst = base["dir"] / name / LOT
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    for p in sorted(dst.glob("*/tumble/*/*/cycle*.csv")):
        out, header = [], None
        for line in p.read_text().splitlines():
            if line.startswith("#") or header is None:
                if not line.startswith("#"):
                    header = line.split(",")
                out.append(line)
                continue
            f = line.split(",")
            iv, it = header.index("voltage_V"), header.index("temp_C")
            if f[iv] != simulate.OVERLOAD:
                f[iv] = f"{volts(float(f[iv]), float(f[it])):.8f}"
            out.append(",".join(f))
        p.write_text("\n".join(out) + "\n")
    meta = lot_reader.load_lot(dst)
    return measure(dst, meta, meta["serials"][0], CFG)


def shift(rec_new, rec_old, keys):
    c1, c0 = rec_new.results["coefficients"], rec_old.results["coefficients"]
    return {k: c1[k]["value"] - c0[k]["value"] for k in keys}


def effect(P, source, x):
    nom = prop.propagate(P, prop.Effects(1))
    got = prop.propagate(P, source.effects(np.asarray(x, float)[None]))
    return {k: got[k][0] - nom[k][0] for k in got}


def inputs(meta, cfg=CFG, R=1000.0, **su):
    m = copy.deepcopy(meta)
    m["stand"]["uncertainty"].update(su)
    return bsrc.stand_inputs(m, cfg, R)


# ------------------------------------------------------------------------------------
# item 8: the voltmeter acts on a bipolar output
# ------------------------------------------------------------------------------------

def test_polarity_difference_of_the_reading_term_enters_k0_and_k2(base):
    """A voltmeter reading V*(1 + d*sign V): the pipeline's k0 and k2 move, by what the
    volt_polarity source says (the common gain alone would cancel in both)."""
    d = 3.5e-5                                         # 0.0035 % of reading
    rec2 = edited(base, "polarity", lambda v, t: v * (1.0 + d * math.copysign(1.0, v)))
    got = shift(rec2, base["rec"], ("K0", "k0", "K2", "k2", "K1"))
    inp = inputs(base["meta"], voltmeter_pct_of_reading=0.0035)
    assert inp["volt_polarity"] == pytest.approx(d)
    src = bsrc.build_sources(base["P"], inp)
    # the readings' error is +d*|V|: the source maps readings to the truth, so -d here
    want = effect(base["P"], src["volt_polarity"], [-d])
    # the error d*|Y| is even in the input: fitted over the positions' |cos| = 1, 1/sqrt 2,
    # 0 it is about 0.1 d K1 in K0 and 0.9 d K1 in K2 (in g: 0.1 d in k0, 0.9 d in k2)
    K1 = base["rec"].results["coefficients"]["K1"]["value"]
    for k, frac in (("K0", 0.05 * K1), ("k0", 0.05), ("K2", 0.5 * K1), ("k2", 0.5)):
        assert abs(got[k]) > frac * d, k                      # not cancelled
        assert got[k] == pytest.approx(want[k], rel=0.03), k
    # the common gain of the same size cancels exactly in the ratios k0, k2
    gain = effect(base["P"], src["volt_gain"], [d])
    assert abs(gain["k0"]) < 1e-12 and abs(gain["k2"]) < 1e-12


def test_non_linearity_enters_K0_K2_K3_as_it_acts(base):
    """A curved voltmeter (an error e(V) within +-1.5 L that changes on the scale of volts,
    as a non-linearity over a 10 V range does): the per-level source at e(level voltages)
    reproduces the pipeline's shift of K0, K1, K2, K3."""
    L = 2.0e-5                                          # 0.0002 % of the 10 V range
    e = lambda v: L * (math.cos(math.pi * v / 4) + 0.5 * math.sin(math.pi * v / 3))  # noqa
    rec2 = edited(base, "inl", lambda v, t: v + e(v))
    got = shift(rec2, base["rec"], ("K0", "K1", "K2", "K3"))
    inp = inputs(base["meta"], voltmeter_linearity_pct_of_range=0.0002)
    assert inp["volt_linearity_V"] == pytest.approx(L)
    src = bsrc.build_sources(base["P"], inp)["volt_linearity"]
    P = base["P"]
    i0 = [i for i, r in enumerate(P.runs) if r["setpoint_C"] == 20 and r["mount"] == "OA"][0]
    level_V = [P.Ybar[i0, j] * P.R_ohm * 1e-3 for j in (0, 1, 2, 3, 4)]
    want = effect(P, src, [e(v) for v in level_V])
    for k in ("K0", "K1", "K2", "K3"):
        assert abs(got[k]) > 0, k
        assert got[k] == pytest.approx(want[k], rel=0.05, abs=1e-9), k


# ------------------------------------------------------------------------------------
# item 5: the stated calibrations as they act
# ------------------------------------------------------------------------------------

def test_resistor_tempco_in_the_chamber_goes_into_betaT(base):
    """The resistor at the chamber temperature, R(T) = R(1 + a(T - T0)): the readings
    scale with it; betaT moves by -a (ppm/degC), K1 at T0 and k0 do not move."""
    a = 5e-6
    T0 = base["rec"].results["reference_temperature_C"]
    rec2 = edited(base, "tempco", lambda v, t: v * (1.0 + a * (t - T0)))
    got = shift(rec2, base["rec"], ("betaT1", "betaT2", "K1", "k0", "lambdaT1"))
    for k in ("betaT1", "betaT2"):
        assert got[k] == pytest.approx(a * 1e6, rel=0.05), k
    K1 = base["rec"].results["coefficients"]["K1"]["value"]
    assert abs(got["K1"]) / K1 < 0.05 * a * 60
    inp = inputs(base["meta"], sense_resistor_tempco_ppm_per_C=5, sense_resistor_in_chamber=True)
    src = bsrc.build_sources(base["P"], inp)["resistor_tempco"]
    want = effect(base["P"], src, [-a])
    for k in ("betaT1", "betaT2"):
        assert want[k] == pytest.approx(got[k], rel=0.05), k
    assert abs(want["k0"]) < 1e-12 and abs(want["lambdaT1"]) < 1e-12   # ratios in a run
    # outside the chamber: a scale within tempco x the lab's band, nothing in betaT
    out = inputs(base["meta"], sense_resistor_tempco_ppm_per_C=5, sense_resistor_in_chamber=False)
    srcs = bsrc.build_sources(base["P"], out)
    assert "resistor_tempco" not in srcs
    so = srcs["resistor_lab"]
    lab = sc.policy(CFG)[2]
    assert so.std[0] == pytest.approx(5e-6 * lab / math.sqrt(3))
    assert abs(effect(base["P"], so, [1e-5])["betaT1"]) < 1e-9


def test_stated_values_enter_as_stated(base):
    m = base["meta"]
    inp = bsrc.stand_inputs(m, CFG, 1000.0)
    st, su = m["stand"], m["stand"]["uncertainty"]
    assert inp["assumed"] == []
    assert inp["g_local_m_s2"] == st["g_local_uncertainty_m_s2"]
    assert inp["fixture_rad"] == su["fixture_alignment_rad"]
    assert inp["item_temperature_C"] == su["item_temperature_C"]
    assert inp["resistor_ohm"] == pytest.approx(su["sense_resistor_ohm"] + 0.005)
    assert inp["resistor_tempco_per_C"] == pytest.approx(su["sense_resistor_tempco_ppm_per_C"]
                                                         * 1e-6)
    assert inp["resistor_in_chamber"] is su["sense_resistor_in_chamber"]
    assert inp["volt_linearity_V"] == pytest.approx(
        su["voltmeter_linearity_pct_of_range"] / 100 * su["voltmeter_range_V"])


def _without(meta, field):
    m = copy.deepcopy(meta)
    path = sc.FIELDS[field]
    d = m
    for p in path[:-1]:
        d = d[p]
    del d[path[-1]]
    return m


@pytest.mark.parametrize("field", list(sc.FIELDS))
def test_missing_field_is_assumed_conservatively_and_named(base, field):
    """Policy assume: the field is named as assumed, its limit is the configured one
    (never zero, never the old silent defaults), and the budget is not smaller."""
    m = _without(base["meta"], field)
    inp = bsrc.stand_inputs(m, CFG, 1000.0)
    (got,) = inp["assumed"]
    assert got[0] == field
    a = CFG["uncertainty"]["stated_calibrations"]["assumed"]
    want = {"sense_resistor_ohm": ("resistor_ohm", a["sense_resistor_ppm"] * 1e-3 + 0.005),
            "sense_resistor_tempco_ppm_per_C": ("resistor_tempco_per_C",
                                                a["sense_resistor_tempco_ppm_per_C"] * 1e-6),
            "sense_resistor_in_chamber": ("resistor_in_chamber", None),
            "g_local_uncertainty_m_s2": ("g_local_m_s2", a["g_local_uncertainty_m_s2"]),
            "fixture_alignment_rad": ("fixture_rad", a["fixture_alignment_rad"]),
            "item_temperature_C": ("item_temperature_C", a["item_temperature_C"]),
            "voltmeter_linearity_pct_of_range": ("volt_linearity_V", inp["volt_offset_V"])}
    if field in want:
        key, v = want[field]
        assert inp[key] == pytest.approx(v) if v is not None else inp[key] is None
    flags = sc.assumed_flags({"inputs": inp})
    (f,) = flags
    assert f["code"] == "stand_limit_assumed" and field in f["message"]
    # the budget with the assumption is never smaller than with the demo's stated value
    P = base["P"]
    u_st = prop.gum_first_order(P, bsrc.build_sources(P, bsrc.stand_inputs(base["meta"], CFG,
                                                                           1000.0)))[0]
    u_as = prop.gum_first_order(P, bsrc.build_sources(P, inp))[0]
    for k in u_st:   # (beyond the rounding of the central differences)
        assert u_as[k] >= u_st[k] * (1 - 1e-5), (field, k)


def test_refuse_policy_names_the_missing_field_with_its_line(base, tmp_path):
    cfg = copy.deepcopy(CFG)
    cfg["uncertainty"]["stated_calibrations"]["missing"] = "refuse"
    lot = base["dir"] / "arch" / LOT
    text = (lot / "lot.yaml").read_text()
    dst = tmp_path / LOT
    shutil.copytree(lot, dst)
    cut = text.replace("    fixture_alignment_rad: 1.0e-4\n", "")
    assert cut != text
    (dst / "lot.yaml").write_text(cut)
    meta = lot_reader.load_lot(dst)
    with pytest.raises(InputError) as e:
        calibrate(dst, meta, meta["serials"][0], cfg)
    (r,) = [r for r in e.value.reasons if "fixture_alignment_rad" in r["message"]]
    lines = cut.splitlines()
    assert r["file"] == "lot.yaml" and lines[r["line"] - 1].strip() == "uncertainty:"
    assert "stand.uncertainty.fixture_alignment_rad is not stated" in r["message"]
    # through the product: rejected.json, no certificate; with policy assume it issues
    out = tmp_path / "results" / LOT
    issue_job.run_chunk(dst, out, [meta["serials"][0]["serial"]], cfg, tmp_path / "st.json")
    issue_job.lot_summary(dst, out, [tmp_path / "st.json"], cfg)
    rej = yaml.safe_load((out / "rejected.json").read_text())
    assert any("fixture_alignment_rad" in x["message"] for x in rej[0]["reasons"])
    assert not list(out.rglob("certificate.pdf"))
