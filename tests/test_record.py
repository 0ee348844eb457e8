"""The per-serial record is read only: no step changes what it was given (issue 16)."""
from __future__ import annotations

import copy
import dataclasses
import pathlib

import numpy as np
import pytest
from _shared import suite_config

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.issuance import issued_json
from accelcal.run.serial import evaluate, measure
from accelcal.science import results_json, serial_flags, series
from accelcal.science.record import SerialRecord

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = suite_config()
CFG["uncertainty"]["mc_draws"] = 2000


def snapshot(o):
    """A comparable deep copy: arrays by dtype, shape and bytes (NaN compares equal)."""
    if dataclasses.is_dataclass(o):
        return ("record", snapshot(dataclasses.asdict(o)))
    if isinstance(o, dict):
        return ("dict", tuple((k, snapshot(v)) for k, v in o.items()))
    if isinstance(o, (list, tuple)):
        return (type(o).__name__, tuple(snapshot(v) for v in o))
    if isinstance(o, np.ndarray):
        return ("array", o.dtype.str, o.shape, o.tobytes())
    if isinstance(o, float) and o != o:
        return ("nan",)
    return o


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    simulate.write_lot(d, "LREC", 1, seed=3)
    meta = lot_reader.load_lot(d / "LREC")
    return measure(d / "LREC", meta, meta["serials"][0], CFG), meta


def test_record_fields_cannot_be_reassigned(measured):
    rec, _ = measured
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.results = {}
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.budget = {}


def test_evaluation_leaves_the_measured_record_as_it_was(measured):
    rec, meta = measured
    before = snapshot(rec)
    done = evaluate(rec, meta, CFG, "t", "0" * 64)
    assert snapshot(rec) == before
    # the evaluated record is a new one: budget, U and the statement's parts added there
    assert rec.budget is None and done.budget is not None
    assert "conformity" not in rec.results and "conformity" in done.results
    assert rec.results["coefficients"]["K1"]["U"] is None
    assert done.results["coefficients"]["K1"]["U"] > 0
    # what the measurement gave is carried over unchanged
    assert done.runs is rec.runs and done.tmodels is rec.tmodels


def test_flags_step_returns_the_flags_and_changes_nothing(measured):
    rec, meta = measured
    done = evaluate(rec, meta, CFG, "t", "0" * 64)
    before = snapshot(done)
    flags = serial_flags.finish_flags(done, copy.deepcopy(done.budget), CFG)
    assert snapshot(done) == before
    # a second evaluation of an evaluated record lists each flag once, as the first did
    assert flags == list(done.results["quality_flags"]) == list(done.quality_flags)


def test_partial_record_for_readers():
    """Every field has an empty default, so a reader can be given only what it needs."""
    r = SerialRecord(runs=({"mount": "OA"},))
    assert r.results == {} and r.budget is None and r.quality_flags == ()


# --- results_json: the one builder and its unit tables ---------------------------------
def test_every_unit_of_a_results_json_comes_from_the_one_table(measured):
    """Stability and hysteresis make their own entries: their units must agree too."""
    rec, meta = measured
    res = evaluate(rec, meta, CFG, "t", "0" * 64).results
    assert list(res["coefficients"]) == [k for k in results_json.COEFF_UNITS
                                         if k in res["coefficients"]]
    for k, e in res["coefficients"].items():
        assert e["unit"] == results_json.COEFF_UNITS[k], k
    for name, m in res["temperature_models"].items():
        assert m["unit"] == results_json.COEFF_UNITS[name], name
    budget = res["uncertainty_budget"]["coefficients"]
    for k, b in budget.items():
        assert b["unit"] == results_json.COEFF_UNITS[k], k


def test_ids_come_first_and_nothing_else_moves(measured):
    rec, meta = measured
    res = evaluate(rec, meta, CFG, "t", "0" * 64).results
    st = issued_json.statement(res, "a" * 64, {"status": "unsigned draft"})
    out = issued_json.with_ids(st, "LREC", res["serial"], 2, "CAL/LREC/X/R1", "9.9")
    assert list(out)[:7] == ["format_version", "lot", "serial", "product", "certificate_id",
                             "revision", "supersedes"]
    assert out["certificate_id"] == f"CAL/LREC/{res['serial']}/R2"
    assert [k for k in out if k not in list(out)[:7]] == [k for k in st if k not in list(out)[:4]]
    assert out["provenance"]["software_version"] == "9.9"
    assert st["provenance"]["software_version"] == "t"          # the input is not changed
    assert list(st)[-1] == "signature" and "templates_sha256" not in res["provenance"]


def test_entry_of_a_missing_value_has_its_reason():
    e = results_json.entry("k0", float("nan"), "no tumble run")
    assert e == {"value": None, "unit": "g", "U": None, "k": None, "reason": "no tumble run"}
    assert results_json.entry("K1", np.float64(1.25)) == {"value": 1.25, "unit": "mA/g",
                                                          "U": None, "k": None}


# --- series: which runs feed which temperature fit -------------------------------------
def test_the_fits_are_the_table_s_series_over_the_table_s_runs(measured):
    rec, _ = measured
    T0 = rec.results["reference_temperature_C"]
    assert list(rec.tmodels) == [s for s in series.SERIES if series.runs_of(s, rec.runs)]
    for name, h in rec.tmodels.items():
        _, num, den = series.SERIES[name]
        mounts = series.RUN_SETS[series.run_set(name)]
        rs = [r for r in rec.runs if r["mount"] in mounts]
        assert h["runs"] == [(r["mount"], r["setpoint_C"]) for r in rs], name
        c = [r["lsq"]["coeffs"] for r in rs]
        want = [x[num] / (x[den] if den else 1.0) for x in c]
        assert np.allclose(h["y"], want, rtol=1e-15, atol=0), name
        assert np.array_equal(h["dT_C"], [r["temperature_C"] - T0 for r in rs]), name


def test_uncertainty_propagates_over_the_same_run_sets():
    """The Monte Carlo's hinge series (mc_problem.SERIES, RATIO_SERIES) use the table's
    run sets; a series tested for lack of fit is one of them."""
    from accelcal.uncertainty import mc_problem

    for name in list(mc_problem.SERIES) + list(mc_problem.RATIO_SERIES):
        assert mc_problem.series_set(name) == series.run_set(name), name
    assert set(series.LACK_OF_FIT_SERIES) <= set(mc_problem.SERIES) | set(
        mc_problem.RATIO_SERIES)


def test_a_mount_not_tested_is_the_reason_of_its_series():
    assert series.absent_reason("deltaP") == "mount PA not tested"
    assert series.absent_reason("MiP") == "mount OA not tested"
    assert series.absent_reason("k0") is None
    runs = [{"mount": "OA"}, {"mount": "PA"}, {"mount": "OA"}]
    assert series.runs_of("deltaP", runs) == [runs[1]]
    assert series.runs_of("K1", runs) == runs


def test_the_certificate_reads_the_record_and_changes_nothing(measured):
    """The last reader (report.certificate_pdf: plots, tables, budget) leaves the record and
    the statement as they were."""
    from accelcal.issuance import cert_signing, report
    from accelcal.run import job_files

    rec, meta = measured
    done = evaluate(rec, meta, CFG, "t", "0" * 64)
    res = issued_json.with_ids(issued_json.statement(done.results, "0" * 64,
                                                       cert_signing.signature_record(CFG)),
                                "LREC", done.results["serial"], 1, None)
    before, res_before = snapshot(done), snapshot(res)
    pdf = report.certificate_pdf(res, done, meta, CFG, job_files.json_bytes(res))
    assert pdf.startswith(b"%PDF")
    assert snapshot(done) == before and snapshot(res) == res_before
