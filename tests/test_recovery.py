"""Recovery of the simulated truth at T0 from noisy stands (issue 2 acceptance)."""
import copy

import numpy as np
import pytest
from _shared import suite_config

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.run.serial import measure
from accelcal.science import model

CFG = suite_config()
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}


@pytest.fixture(scope="module", params=[11, 12, 13])
def lot(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(f"arch{request.param}")
    truths = simulate.write_lot(d, "LREC", n_serials=2, seed=request.param, stand=FAST_STAND)
    meta = lot_reader.load_lot(d / "LREC")
    outs = {s["serial"]: measure(d / "LREC", meta, s, CFG)
            for s in meta["serials"]}
    return truths, outs, meta


def test_coefficients_at_T0_within_tolerance(lot):
    truths, outs, _ = lot
    for s, t in truths.items():
        c = outs[s].results["coefficients"]
        assert abs(c["K1"]["value"] / t["K1_mA_per_g"] - 1) < 25e-6
        assert abs(c["k0"]["value"] - t["k0_g"]) < 15e-6
        assert abs(c["k2"]["value"] - t["k2_g_per_g2"]) < 8e-6
        assert abs(c["k3"]["value"] - t["k3_g_per_g3"]) < 10e-6
        assert abs(c["deltaO"]["value"] - t["deltaO_rad"]) < 40e-6
        assert abs(c["deltaP"]["value"] - t["deltaP_rad"]) < 40e-6
        assert abs(c["deltaIP"]["value"] - t["deltaIP_g_per_g2"]) < 40e-6


def test_measured_temperatures_not_setpoints_are_used(lot):
    truths, outs, _ = lot
    for s, t in truths.items():
        for r in outs[s].results["per_temperature"]:
            T_true = t["run_temperatures_C"][(r["mount"], r["setpoint_C"])]
            assert r["temperature_C"] == pytest.approx(T_true, abs=0.01)
        # the chamber is off its setpoint: the T0 run's own K1 is off by beta*dT,
        # the value at exactly T0 is not
        r0 = [r for r in outs[s].results["per_temperature"]
              if r["mount"] == "OA" and r["setpoint_C"] == 20][0]
        K1_T0 = outs[s].results["coefficients"]["K1"]["value"]
        err_run = abs(r0["K1"] / t["K1_mA_per_g"] - 1)
        err_T0 = abs(K1_T0 / t["K1_mA_per_g"] - 1)
        dT = abs(r0["temperature_C"] - 20)
        if dT > 0.15:  # offset large enough to matter (~75 ppm and more)
            assert err_T0 < err_run


def test_g_local_is_not_taken_as_one_g(lot):
    truths, outs, meta = lot
    shift = meta["stand"]["g_local_m_s2"] / model.G_N_M_S2 - 1
    assert shift * 1e6 == pytest.approx(403, abs=1)
    for s, t in truths.items():
        run = [r for r in outs[s].runs if r["mount"] == "OA" and r["setpoint_C"] == 20][0]
        wrong = model.solve_lsq(run["Y_mA"], 1.0, "OA")["coeffs"]["K1"]
        right = model.solve_lsq(run["Y_mA"], outs[s].gamma, "OA")["coeffs"]["K1"]
        # treating g_local as 1 g inflates K1 by ~403 ppm; the pipeline does not
        assert (wrong / right - 1) * 1e6 == pytest.approx(403, abs=1)
        K1 = outs[s].results["coefficients"]["K1"]["value"]
        assert abs(K1 / t["K1_mA_per_g"] - 1) < 25e-6


def test_closed_form_difference_recorded_and_small(lot):
    _, outs, _ = lot
    for o in outs.values():
        for r in o.results["per_temperature"]:
            d = r["closed_form_minus_lsq"]
            assert set(d) >= {"K0", "K1", "K2", "K3", "M"}
            # noise only: closed forms and least squares weigh the same data
            # differently, so they differ by a few ppm of K1 at most
            assert abs(d["K1"]) / r["K1"] < 30e-6


def test_hinge_slopes_recovered(lot):
    truths, outs, _ = lot
    for s, t in truths.items():
        c = outs[s].results["coefficients"]
        assert c["betaT1"]["value"] == pytest.approx(t["betaT1_ppm_per_degC"], abs=1.0)
        assert c["betaT2"]["value"] == pytest.approx(t["betaT2_ppm_per_degC"], abs=1.0)
        assert c["lambdaT1"]["value"] == pytest.approx(t["lambdaT1_g_per_degC"], abs=0.5e-6)
        assert c["lambdaT2"]["value"] == pytest.approx(t["lambdaT2_g_per_degC"], abs=0.5e-6)


def test_pa_mount_absent_gives_not_tested(tmp_path):
    st = {**FAST_STAND, "mounts": ["OA"]}
    simulate.write_lot(tmp_path, "LOA", n_serials=1, seed=5, stand=st)
    meta = lot_reader.load_lot(tmp_path / "LOA")
    out = measure(tmp_path / "LOA", meta, meta["serials"][0], copy.deepcopy(CFG))
    c = out.results["coefficients"]
    for k in ("MP", "deltaP", "gammaPT1", "gammaPT2"):
        assert c[k]["value"] is None and "PA" in c[k]["reason"]
    assert c["MO"]["value"] is not None
    assert np.isfinite(c["K1"]["value"])
