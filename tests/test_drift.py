"""Temperature drift inside a tumble run: correction, flag, rejection (issue 11)."""
from __future__ import annotations

import copy
import dataclasses
import pathlib

import numpy as np
import pytest
from _shared import suite_config

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.ingest.csv_tables import InputError
from accelcal.run import job_files
from accelcal.run.serial import evaluate, measure
from accelcal.science import model, tumble_runs

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = suite_config()
STAND = {"launches_s": [600, 600, 3 * 3600], "ramp": False,
         # the budget the drift sizes below were set against: the stand's stated
         # calibrations (issue 23) as zero and g_local to 5e-5 m/s^2, as the simulator's
         # lot.yaml read before it stated them (a larger U would hide the drift flag)
         "g_local_uncertainty_m_s2": 5e-5,
         "lot_uncertainty": {"acceleration_setting_g": 2.0e-5, "voltmeter_pct_of_range": 0.003,
                             "voltmeter_range_V": 10, "temperature_C": 0.1, "level_arcsec": 2,
                             "sense_resistor_ohm": 0.0, "sense_resistor_tempco_ppm_per_C": 0.0,
                             "sense_resistor_in_chamber": False, "item_temperature_C": 0.0,
                             "voltmeter_linearity_pct_of_range": 0.0,
                             "fixture_alignment_rad": 0.0}}


def drifting_cycle(drift_C):
    """A tumble_cycle_csv whose chamber (and item) temperature rises by ``drift_C`` over
    the run's cycles, linearly in block order; the output follows the true coefficients at
    each block's temperature (the simulator's own model, eq. 1)."""
    def cycle(truth, stand, mount, T_run_C, rng, R_ohm, header_comment=None, **_):
        c_idx = int(header_comment[1].rsplit(" ", 1)[1])     # "setpoint +20 C, cycle 2"
        n_cyc = stand["cycles"]
        T0 = stand["reference_temperature_C"]
        gamma = stand["g_local_m_s2"] / model.G_N_M_S2
        n = stand["readings_per_position"]
        rows, clock, k = [], 0.0, 0
        for st, order in (("FS", range(1, 10)), ("BS", range(9, 0, -1))):
            for J in order:
                frac = ((c_idx - 1) * 18 + k + 0.5) / (18 * n_cyc)
                T = T_run_C + drift_C * (frac - 0.5)
                c = simulate.coefficients_at(truth, T, T0, mount)
                theta = model.position_angles_rad([J])[0] + rng.normal(0, stand["head_error_rad"])
                y = simulate.output_mA(c, gamma, mount, np.full(n, theta))
                y = y + rng.normal(0.0, stand["noise_g"] * c["K1"], n)
                temp = T + rng.normal(0.0, stand["temp_noise_C"], n)
                for i in range(n):
                    rows.append(f"{clock + i:.1f},{J},{st},{y[i] * 1e-3 * R_ohm:.8f},"
                                f"{temp[i]:.3f}")
                clock += n + 10.0
                k += 1
        return "time_s,position,stroke,voltage_V,temp_C\n" + "\n".join(rows) + "\n"
    return cycle


def lot(tmp, monkeypatch, drift_C, seed=3, name="LDRIFT"):
    if drift_C:
        monkeypatch.setattr(simulate, "tumble_cycle_csv", drifting_cycle(drift_C))
    truths = simulate.write_lot(tmp, name, 1, seed=seed, stand=STAND)
    monkeypatch.undo()
    meta = lot_reader.load_lot(tmp / name)
    return meta, truths[meta["serials"][0]["serial"]], tmp / name


def process(meta, lot_dir, cfg=CFG):
    return measure(lot_dir, meta, meta["serials"][0], copy.deepcopy(cfg))


def finish(out, meta, draws=2000):
    cfg = copy.deepcopy(CFG)
    cfg["uncertainty"]["mc_draws"] = draws
    return evaluate(out, meta, cfg, "test", "0" * 64).results["quality_flags"]


@pytest.fixture(scope="module")
def steady(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    meta, truth, d = lot(tmp_path_factory.mktemp("steady"), mp, 0.0)
    return meta, truth, d, process(meta, d)


@pytest.fixture(scope="module")
def drift1(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    meta, truth, d = lot(tmp_path_factory.mktemp("drift1"), mp, 1.0)
    return meta, truth, d, process(meta, d)


def test_one_degree_drift_no_longer_inflates_k1(steady, drift1, monkeypatch):
    k1_steady = steady[3].results["coefficients"]["k1"]["value"]
    k1_drift = drift1[3].results["coefficients"]["k1"]["value"]
    assert k1_steady < 40                                   # ~20 ppm of stroke scatter
    assert k1_drift < 1.5 * k1_steady + 5, (k1_steady, k1_drift)
    # control: without the correction the same data give k1 of some hundreds of ppm
    monkeypatch.setattr(tumble_runs, "correct_drift", lambda runs, *a, **k: runs)
    raw = process(drift1[0], drift1[2]).results["coefficients"]["k1"]["value"]
    assert raw > 150, raw


def test_drift_correction_keeps_values_at_T0(drift1):
    _, truth, _, out = drift1
    c = out.results["coefficients"]
    assert abs(c["K1"]["value"] / truth["K1_mA_per_g"] - 1) < 25e-6
    assert abs(c["k0"]["value"] - truth["k0_g"]) < 15e-6
    assert c["betaT1"]["value"] == pytest.approx(truth["betaT1_ppm_per_degC"], abs=1.0)
    # the drift rate is measured from the block medians: 1 degC over the run's blocks
    rates = [d["rate_C_per_h"] for d in out.results["drift_correction"]]
    run_s = 18 * (STAND.get("readings_per_position", 20) + 10) * 3
    assert np.allclose(rates, 3600.0 / run_s, rtol=0.1)


def test_flag_for_a_drift_that_matters_and_none_without_drift(steady, drift1):
    codes = [f["code"] for f in finish(steady[3], steady[0])]
    assert "temperature_drift" not in codes
    flags = finish(drift1[3], drift1[0])
    drift = [f for f in flags if f["code"] == "temperature_drift"]
    # every run drifted alike: one flag per run, naming the run's folder
    assert len(drift) == 6
    assert {f["file"].split("/tumble/")[1] for f in drift} == {
        f"{m}/T{s:+d}" for m in ("OA", "PA") for s in (-40, 20, 80)}
    assert all("degC/h" in f["message"] and "U(K1)" in f["message"] for f in drift)


def test_run_rejected_only_when_the_drift_effect_exceeds_U(tmp_path, monkeypatch):
    meta, _, d = lot(tmp_path, monkeypatch, 4.0, name="LDRIFT4")
    out = process(meta, d)                                # values are still computed
    with pytest.raises(InputError) as e:
        finish(out, meta)
    msgs = [r["message"] for r in e.value.reasons]
    assert len(msgs) == 6 and all("larger than the uncertainty" in m for m in msgs)
    assert all(r["file"].startswith(meta["serials"][0]["serial"] + "/tumble/")
               for r in e.value.reasons)


def test_one_bad_temperature_reading_neither_rejects_nor_moves_the_run(steady, tmp_path):
    import shutil

    meta, _, d0, out0 = steady
    d = tmp_path / d0.name
    shutil.copytree(d0, d)
    f = d / meta["serials"][0]["serial"] / "tumble" / "OA" / "T+20" / "cycle2.csv"
    lines = f.read_text().splitlines()
    parts = lines[100].split(",")
    parts[4] = "150.000"                                  # one reading 130 degC off
    lines[100] = ",".join(parts)
    f.write_text("\n".join(lines) + "\n")
    out = process(meta, d)
    T = {(r["mount"], r["setpoint_C"]): r["temperature_C"]
         for r in out.results["per_temperature"]}
    T_0 = {(r["mount"], r["setpoint_C"]): r["temperature_C"]
           for r in out0.results["per_temperature"]}
    assert T[("OA", 20)] == pytest.approx(T_0[("OA", 20)], abs=0.01)
    codes = [x["code"] for x in finish(out, meta)]
    assert "temperature_drift" not in codes


def test_flags_of_other_codes_are_kept_and_ordered_last(steady):
    """A flag added by another step (a code this module does not make) survives."""
    from accelcal.issuance import report

    meta, _, _, out = steady
    out = dataclasses.replace(out, quality_flags=(
        {"code": "identical_data", "message": "two files are identical", "file": None,
         "line": None},) + out.quality_flags)
    flags = finish(out, meta)
    assert flags[-1]["code"] == "identical_data"
    assert flags[0]["code"] == "temperature_model_unchecked"
    assert report.flag_rows({"quality_flags": flags})[-1]["title"] == "Identical data"


def test_certificate_of_a_drifting_serial_says_so_and_keeps_four_pages(drift1):
    """Six drift flags are printed once each, in words, without a page of their own."""
    from accelcal.issuance import cert_pdf, report

    meta, _, _, out = drift1
    cfg = copy.deepcopy(CFG)
    cfg["uncertainty"]["mc_draws"] = 2000
    out = evaluate(out, meta, cfg, "t", "0" * 64)
    res = copy.deepcopy(out.results)
    res.update(certificate_id="CAL/LDRIFT/X/R1", revision=1, supersedes=None)
    res["provenance"]["templates_sha256"] = "0" * 64
    pdf = report.certificate_pdf(res, out, meta, cfg, job_files.json_bytes(res))
    pages = cert_pdf.pdf_page_texts(pdf)
    text = " ".join(" ".join(pages).split())
    assert "Temperature drift during a run (temperature_drift)" in text
    for m in ("OA", "PA"):
        for sp in (-40, 20, 80):
            assert f"run tumble/{m}/T{sp:+d}: 2." in text
    assert text.count("item lagging the sensor by 120 s") == 1
    # the demo's pages: 4, and 1 more for "For the navigation system" (issue 24)
    assert len(pages) == 5
