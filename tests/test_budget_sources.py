"""Issue 11, uncertainty budget: the dividing head's angle error (one head, every run),
the voltmeter's two terms used once each, item temperature, fixture alignment,
temperature hysteresis, and the lot.yaml fields that feed them (old files stay valid).

Sensitivities are checked against the physics (exact eq. 1 outputs at perturbed angles,
one-to-one rotations into delta), not against numbers taken from the code.
"""
import itertools
import math

import numpy as np
import pytest
import yaml
from test_uncertainty import CFG, DEMO_U, NO_STATED, T0, simulate_runs

from accelcal import simulate
from accelcal.archive import lot_reader, yaml_reader
from accelcal.science import model
from accelcal.uncertainty import budget_sources as bsrc
from accelcal.uncertainty import mc_problem
from accelcal.uncertainty import propagation as prop
from accelcal.uncertainty import random_components as rcomp

R3 = math.sqrt(3.0)
GAMMA = simulate.DEFAULT_STAND["g_local_m_s2"] / model.G_N_M_S2


def _meta(su):
    # the stated calibrations (issue 23) the tests do not vary: stated as zero (the
    # stand of simulate_runs has none of these errors), so nothing is assumed
    return {"stand": {"g_local_m_s2": simulate.DEFAULT_STAND["g_local_m_s2"],
                      "g_local_uncertainty_m_s2": 5e-5, "uncertainty": {**NO_STATED, **su}}}


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(11)
    tr, runs, R = simulate_runs(rng, {**DEMO_U, "acceleration_setting_g": 0.0}, 0.0, 0.0)
    return tr, mc_problem.Problem(runs, GAMMA, R, T0), R


def _by_source(P, su, R, hT=None):
    inp = bsrc.stand_inputs(_meta(su), CFG, R, hT)
    return inp, prop.gum_first_order(P, bsrc.build_sources(P, inp))[1]


def test_head_angle_effect_is_eq1_at_the_perturbed_angles(problem):
    """One angle error per graduation, the same in every run: the source's image equals
    re-solving eq. 1 outputs computed at theta_J + eps_J (positions 1 and 9 share eps_1)."""
    _, P, R = problem
    su = {**DEMO_U, "head_angle_arcsec": 3.0}
    src = bsrc.build_sources(P, bsrc.stand_inputs(_meta(su), CFG, R))["head_angle"]
    eps = np.array([[2.0, -1.0, 0.5, 3.0, -2.5, 1.5, -0.5, 1.0]]) * bsrc.ARCSEC_RAD
    got = prop.propagate(P, src.effects(eps))
    th = model.position_angles_rad() + eps[0][[0, 1, 2, 3, 4, 5, 6, 7, 0]]
    dY = np.array([[P.output_at(i, th) - P.output_at(i, model.position_angles_rad())
                    for i in range(P.R)]])
    ref = prop.propagate(P, prop.Effects(1, dY=dY))
    nom = prop.propagate(P, prop.Effects(1))
    for k in ("K0", "K1", "k0", "deltaO", "deltaP", "lambdaT1", "betaT2"):
        d_ref = ref[k][0] - nom[k][0]
        assert abs(d_ref) > 0, k
        assert got[k][0] - nom[k][0] == pytest.approx(d_ref, rel=1e-4), k


def test_head_angle_is_common_to_every_run(problem):
    """A shared error moves every run alike: it cancels in the temperature slopes, where
    the same limit applied per run independently would not (the per-run level rotation
    is exactly such an independent error with the same sensitivity)."""
    _, P, R = problem
    zero = {**{k: 0.0 for k in DEMO_U}, "voltmeter_range_V": 10}
    inp, by = _by_source(P, {**zero, "head_angle_arcsec": 2.0, "level_arcsec": 2.0}, R)
    # a constant angle on every graduation is a rotation: delta moves one to one
    for k in ("deltaO", "deltaP"):
        assert by[k]["head_angle"] > 0.3 * by[k]["level"], k
    # slopes: the common error cancels to a small fraction of the independent one
    for k in ("gammaOT1", "gammaOT2", "gammaPT1", "gammaPT2"):
        assert by[k]["head_angle"] < 0.2 * by[k]["level"], k
    # ... and of its own effect on the value at T0 (over the 60 degC of one side)
    K1 = prop.propagate(P, prop.Effects(1))["K1"][0]
    for k in ("lambdaT1", "lambdaT2"):
        assert by[k]["head_angle"] * 60 < 0.05 * by["k0"]["head_angle"], k
    for k in ("betaT1", "betaT2"):
        assert by[k]["head_angle"] * 60 < 0.05 * by["K1"]["head_angle"] / K1 * 1e6, k


def test_head_angle_replaces_acceleration_setting(problem):
    _, P, R = problem
    src_old = bsrc.build_sources(P, bsrc.stand_inputs(_meta(DEMO_U), CFG, R))
    assert "head" in src_old and "head_angle" not in src_old
    both = bsrc.build_sources(P, bsrc.stand_inputs(_meta({**DEMO_U, "head_angle_arcsec": 2}),
                                                 CFG, R))
    assert "head_angle" in both and "head" not in both   # never the same error twice


def test_voltmeter_two_terms_each_once(problem):
    _, P, R = problem
    zero = {**{k: 0.0 for k in DEMO_U}, "voltmeter_range_V": 10}
    nom = prop.propagate(P, prop.Effects(1))
    # 34401A, 10 V range: 0.0035 % of reading + 0.0005 % of range
    inp, by = _by_source(P, {**zero, "voltmeter_pct_of_reading": 0.0035,
                             "voltmeter_pct_of_range": 0.0005}, R)
    assert inp["volt_offset_V"] == pytest.approx(0.0005 / 100 * 10)
    assert inp["volt_gain"] == pytest.approx(0.0035 / 100)
    # (rel 1e-4: with k0 hinge-fitted per run, K0 = k0 * K1(T0) carries the offset divided
    # and multiplied by K1 of slightly different temperatures)
    assert by["K0"]["volt_offset"] == pytest.approx(0.0005 / 100 * 10 / R * 1e3 / R3, rel=1e-4)
    assert by["K1"]["volt_gain"] / nom["K1"][0] == pytest.approx(0.0035 / 100 / R3, rel=1e-3)
    # older files: "% of range" alone keeps its meaning (config voltmeter_error: both)
    inp_old, by_old = _by_source(P, {**zero, "voltmeter_pct_of_range": 0.003}, R)
    assert inp_old["volt_offset_V"] == pytest.approx(0.003 / 100 * 10)
    assert inp_old["volt_gain"] == pytest.approx(0.003 / 100)
    cfg_off = {**CFG, "uncertainty": {**CFG["uncertainty"], "voltmeter_error": "offset"}}
    inp_o = bsrc.stand_inputs(_meta({**zero, "voltmeter_pct_of_range": 0.003}), cfg_off, R)
    assert inp_o["volt_gain"] == 0.0 and inp_o["volt_offset_V"] > 0


def test_item_temperature_fixture_and_hysteresis(problem):
    _, P, R = problem
    zero = {**{k: 0.0 for k in DEMO_U}, "voltmeter_range_V": 10}
    su = {**zero, "item_temperature_C": 0.3, "fixture_alignment_rad": 1e-4}
    hT = 3e-4
    inp, by = _by_source(P, su, R, hT)
    nom = prop.propagate(P, prop.Effects(1))
    # item temperature: the T0 run's error moves K1(T0) along the K1 slope of its side
    i0 = int(np.argmin(np.abs(P.dT)))
    K1s = np.array([P.beta[i][1] for i in range(P.R)])
    # slope of the side of the T0 run, from the two runs of that side (both mounts)
    side = np.flatnonzero(np.sign(P.dT) == np.sign(P.dT[i0]))
    far = side[np.argmax(np.abs(P.dT[side]))]
    slope = (K1s[far] - K1s[i0]) / (P.dT[far] - P.dT[i0])
    assert by["K1"]["item_temperature"] == pytest.approx(
        abs(slope) * 0.3 / R3 / math.sqrt(2), rel=0.25)   # two T0 runs share the weight
    # fixture: a rotation of the item on its fixture goes one to one into delta at T0,
    # the same in every run of a mount: nothing into the slopes or K1
    for k in ("deltaO", "deltaP"):
        assert by[k]["fixture"] == pytest.approx(1e-4 / R3, rel=0.02), k
    for k in ("gammaOT1", "gammaOT2", "gammaPT1", "gammaPT2"):
        assert by[k]["fixture"] < 1e-3 * 1e-4 / R3 / 60, k
    assert by["K1"]["fixture"] < 1e-6 * nom["K1"][0]
    # hysteresis: the runs of a setpoint on one saturated branch, +-hT/2: u = hT/2 on their
    # bias, shared by both mounts' T0 runs, so all of it in k0 at T0 (3 setpoints)
    assert by["k0"]["hysteresis"] == pytest.approx(hT / 2, rel=0.05)
    assert by["K1"]["hysteresis"] < 1e-9 * nom["K1"][0]
    assert by["deltaO"]["hysteresis"] < 1e-9
    x = bsrc.build_sources(P, inp)["hysteresis"].sample(np.random.default_rng(0), 20000)
    assert np.allclose(np.abs(x), hT / 2)
    assert np.std(x) == pytest.approx(hT / 2, rel=0.02)
    # not measured (no ramp): no source
    inp0 = bsrc.stand_inputs(_meta(su), CFG, R, None)
    assert "hysteresis" not in bsrc.build_sources(P, inp0)


def test_new_sources_monte_carlo_matches_first_order(problem):
    _, P, R = problem
    su = {**DEMO_U, "head_angle_arcsec": 2.0, "voltmeter_pct_of_reading": 0.0035,
          "voltmeter_pct_of_range": 0.0005, "item_temperature_C": 0.3,
          "fixture_alignment_rad": 1e-4}
    src = bsrc.build_sources(P, bsrc.stand_inputs(_meta(su), CFG, R, 3e-4))
    assert {"head_angle", "item_temperature", "fixture", "hysteresis"} <= set(src)
    mc = prop.monte_carlo(P, src, 20000, np.random.default_rng(3))
    u_gum, by = prop.gum_first_order(P, src)
    for k in ("K1", "k0", "deltaO", "deltaP", "betaT1", "lambdaT2"):
        assert mc["u"][k] == pytest.approx(u_gum[k], rel=0.04), k
        for sk in ("head_angle", "item_temperature", "fixture", "hysteresis"):
            if by[k][sk] > 0.05 * u_gum[k]:
                assert mc["u_source"][k][sk] == pytest.approx(by[k][sk], rel=0.05), (k, sk)


# ------------------------------------------------------------------------------------
# lot.yaml schema: the new optional fields, older files
# ------------------------------------------------------------------------------------

def _write_lot(tmp_path, edit):
    d = tmp_path / "L1"
    d.mkdir(parents=True)
    doc = yaml.safe_load(simulate.lot_yaml_text("L1", [("AL15-00001", 1000.0)],
                                                simulate.DEFAULT_STAND))
    edit(doc["stand"]["uncertainty"])
    (d / "lot.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return d


NEW = {"head_angle_arcsec": 2, "voltmeter_pct_of_reading": 0.0035, "item_temperature_C": 0.3,
       "fixture_alignment_rad": 1e-4}


def test_schema_accepts_old_and_new_files(tmp_path):
    old = lot_reader.load_lot(_write_lot(tmp_path / "a", lambda u: None))
    assert "head_angle_arcsec" not in old["stand"]["uncertainty"]
    new = lot_reader.load_lot(_write_lot(tmp_path / "b", lambda u: u.update(NEW)))
    assert new["stand"]["uncertainty"]["head_angle_arcsec"] == 2
    # a new file may drop the older acceleration_setting_g for head_angle_arcsec
    only = lot_reader.load_lot(_write_lot(tmp_path / "c", lambda u: (
        u.update(NEW), u.pop("acceleration_setting_g"))))
    inp = bsrc.stand_inputs(only, CFG, 1000.0)
    assert inp["head_g"] == 0 and inp["head_angle_rad"] == pytest.approx(2 * bsrc.ARCSEC_RAD)


@pytest.mark.parametrize("field,value", [
    ("head_angle_arcsec", -1), ("head_angle_arcsec", 1e5), ("head_angle_arcsec", "2"),
    ("voltmeter_pct_of_reading", -0.1), ("voltmeter_pct_of_reading", 35),
    ("item_temperature_C", -0.3), ("item_temperature_C", 300),
    ("fixture_alignment_rad", -1e-4), ("fixture_alignment_rad", 1.0),
])
def test_schema_rejects_bad_new_fields(tmp_path, field, value):
    d = _write_lot(tmp_path, lambda u: u.update({field: value}))
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(d)
    assert field in str(e.value.reasons)


def test_schema_needs_one_head_field(tmp_path):
    d = _write_lot(tmp_path, lambda u: u.pop("acceleration_setting_g"))
    with pytest.raises(yaml_reader.LotError):
        lot_reader.load_lot(d)


def test_certificate_prints_the_interval_not_plus_minus_U():
    from accelcal.issuance import report

    coeffs = {"k1": {"value": 21.3, "unit": "ppm", "U": None, "k": None,
                     "coverage_interval": [14.71, 38.27], "coverage_probability": 0.9545},
              "k0D": {"value": 1.2e-5, "unit": "g", "U": 3.4e-6, "k": 2.0}}
    rows = {r["key"]: r for r in report.table_rows(coeffs, [("k1", "a"), ("k0D", "b")])}
    assert rows["k1"]["interval"] and not rows["k0D"]["interval"]
    # half width 11.8 -> two significant digits, the last place 1 ppm
    assert rows["k1"]["U"] == "[15 … 38]" and rows["k1"]["value"] == "21"
    assert "±" not in rows["k1"]["U"] and rows["k1"]["k"] == ""   # no "(k = 2)"
    assert rows["k0D"]["U"] == "0.34e-5" and rows["k0D"]["k"] == "2"



@pytest.fixture(scope="module")
def problem5():
    rng = np.random.default_rng(12)
    _, runs, R = simulate_runs(rng, {**DEMO_U, "acceleration_setting_g": 0.0}, 0.0, 0.0,
                               setpoints=(-40, -10, 20, 50, 80))
    return mc_problem.Problem(runs, GAMMA, R, T0), R


def test_coverage_factor_from_the_distribution(problem5):
    """Issue 11: U is the p-quantile of |error| of the Monte Carlo distribution, not 2u.
    A rectangular source alone (fixture on delta) gives U = p*a, k = p*sqrt(3) = 1.65;
    many small independent sources (Type A, resolution: nearly normal) give k close to 2."""
    P, R = problem5
    zero = {**{k: 0.0 for k in DEMO_U}, "voltmeter_range_V": 10}
    p = rcomp.coverage_probability(2.0)
    src = bsrc.build_sources(P, bsrc.stand_inputs(_meta({**zero, "fixture_alignment_rad": 1e-4}),
                                                CFG, R))
    mc = prop.monte_carlo(P, src, 20000, np.random.default_rng(1), per_source=False)
    for k in ("deltaO", "deltaP"):
        assert mc["U_p"][k] == pytest.approx(p * 1e-4, rel=0.02), k
        assert mc["U_p"][k] / mc["u"][k] == pytest.approx(p * R3, rel=0.02), k
    for k in ("k0", "k2", "k3", "lambdaT1", "betaT2"):
        assert 1.93 <= mc["U_p"][k] / mc["u"][k] <= 2.1, k


def test_hysteresis_worst_branch_pattern_is_covered(problem5):
    """The branch pattern is fixed by the programme (the same for every serial on it): U
    must cover every one of the 2^5 patterns, with the other sources, at p; and it is
    not inflated beyond the worst one.  2u alone does not (the pattern of a programme
    -40 -> 80 degC leaves k0 hT/2 * 1.29 off; the worst pattern 1.58 hT/2)."""
    P, R = problem5
    zero = {**{k: 0.0 for k in DEMO_U}, "voltmeter_range_V": 10}
    su = {**zero, "voltmeter_pct_of_range": 0.0005, "voltmeter_pct_of_reading": 0.0035,
          "temperature_C": 0.1, "item_temperature_C": 0.3}
    hT = 3e-4
    src = bsrc.build_sources(P, bsrc.stand_inputs(_meta(su), CFG, R, hT))
    rng = np.random.default_rng(5)
    mc = prop.monte_carlo(P, src, 20000, rng, per_source=False)
    p = rcomp.coverage_probability(2.0)
    rest = {sk: s for sk, s in src.items() if sk != "hysteresis"}
    xs = {sk: s.sample(np.random.default_rng(6), 20000) for sk, s in rest.items()}
    E = prop.Effects.combine([rest[sk].effects(x) for sk, x in xs.items()])
    R_ = prop.propagate(P, E)
    nom = prop.propagate(P, prop.Effects(1))
    pats = np.array(list(itertools.product((-1.0, 1.0), repeat=5))) * hT / 2
    H = prop.propagate(P, src["hysteresis"].effects(pats))
    for k in ("k0", "K0", "lambdaT1", "lambdaT2"):
        h = H[k] - nom[k][0]
        cov = [np.mean(np.abs(hh + R_[k] - nom[k][0]) <= mc["U_p"][k]) for hh in h]
        assert min(cov) >= p - 0.01, k            # every pattern covered at p
        assert min(cov) <= p + 0.03, k            # ... and the worst one just so
    # the plain p-quantile of the combined distribution (patterns drawn at random) would
    # leave the worst pattern under-covered: the worst-pattern rule is what covers it
    xh = src["hysteresis"].sample(np.random.default_rng(7), 20000)
    V = prop.propagate(P, prop.Effects.combine([E, src["hysteresis"].effects(xh)]))
    for k in ("k0", "lambdaT2"):
        U_plain = np.quantile(np.abs(V[k] - nom[k][0]), p)
        h = H[k] - nom[k][0]
        worst = h[np.argmax(np.abs(h))]
        assert np.mean(np.abs(worst + R_[k] - nom[k][0]) <= U_plain) < p - 0.05, k


def test_k2_k3_lack_of_fit_is_detected_and_widens_U(problem5):
    """Issue 11: the reported k2, k3 are hinge fits of the per-run ratios; a curvature of
    those ratios against temperature (here 400 ug/g^2 and 800 ug/g^3 at +-60 degC, far above
    the runs' own uncertainty) is found by the lack-of-fit test and its excess enters U
    (source "hinge"); without curvature neither is flagged."""
    import copy
    P0, R = problem5
    inp = bsrc.stand_inputs(_meta(DEMO_U), CFG, R)
    # (issue 23: every tested series returns its term, 0 or small without curvature; the
    # chi-square test's p-value says whether it is significant)
    t0 = {}
    lof0 = prop.lack_of_fit(P0, bsrc.build_sources(P0, inp), np.random.default_rng(2), tests=t0)
    assert t0["k2"][0] > 0.05 and t0["k3"][0] > 0.05
    # the two mounts' composites differ (cross-axis terms: k2' = k2 - Kpp for OA, - Koo
    # for PA): a constant offset between the mounts, 50 ug/g^2, is no lack of fit
    Pm = copy.deepcopy(P0)
    Pm.beta_s[Pm.mount_index == 1, 2] += 50e-6 * Pm.beta_s[Pm.mount_index == 1, 1]
    tm = {}
    prop.lack_of_fit(Pm, bsrc.build_sources(Pm, inp), np.random.default_rng(2), tests=tm)
    assert tm["k2"][0] > 0.05
    P = copy.deepcopy(P0)
    K1r = P.beta_s[:, 1]
    curv = (P.dT / 60.0) ** 2
    P.beta_s[:, 2] += 400e-6 * curv * K1r    # K2 (mA/g^2) -> k2 = K2/K1 curved
    P.beta_s[:, 3] += 800e-6 * curv * K1r    # K3
    src = bsrc.build_sources(P, inp)
    tc = {}
    lof = prop.lack_of_fit(P, src, np.random.default_rng(2), tests=tc)
    assert tc["k2"][0] < 1e-3 and tc["k3"][0] < 1e-3
    assert lof0["k2"][0] < 0.1 * lof["k2"][0] and lof0["k3"][0] < 0.1 * lof["k3"][0]
    # the excess per run: the parabola's residual about the hinge (a few ug), not zero
    for k, a in (("k2", 400e-6), ("k3", 800e-6)):
        assert 0.02 * a < lof[k][0] < a, k
    wide = bsrc.build_sources(P, inp, lof)
    u0 = prop.monte_carlo(P, src, 4000, np.random.default_rng(3), per_source=False)["u"]
    u1 = prop.monte_carlo(P, wide, 4000, np.random.default_rng(3), per_source=False)["u"]
    for k in ("k2", "k3", "K2", "K3"):
        assert u1[k] > 1.2 * u0[k], k
    assert u1["K1"] == pytest.approx(u0["K1"], rel=1e-9)   # other series untouched
