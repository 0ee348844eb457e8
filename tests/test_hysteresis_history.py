"""Issue 23: thermal history (started_utc), hysteresis branches, the -+hT/2 correction."""
from __future__ import annotations

import pathlib
from types import SimpleNamespace

import numpy as np
import pytest
from _shared import snakemake_cmd, suite_config

from accelcal import simulate, simulate_truth
from accelcal.archive import lot_reader
from accelcal.ingest import history
from accelcal.ingest.csv_tables import InputError
from accelcal.run.serial import evaluate, measure
from accelcal.science import hysteresis_steps, measure_steps, tumble_runs

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = suite_config()
FAST = {"launches_s": [300, 300, 300, 1800], "ramp": False}
#: the order the spec's example walks: T0 first (neither branch), up to +80, down to -40
HIST = {**FAST, "hysteresis_in_runs": True, "setpoint_order": [20, 80, -40],
        "started_utc": True}


# ----------------------------------------------------------------------------- parsing

@pytest.mark.parametrize("text, ok", [
    ("2026-12-01T08:12:30Z", True), ("2026-12-01T08:12:30.250Z", True),
    ("2026-12-01T08:12:30+00:00", True), ("2026-12-01T08:12:30+01:00", False),
    ("2026-12-01 08:12:30Z", False), ("2026-13-01T08:12:30Z", False),
    ("2026-12-01T25:00:00Z", False), ("yesterday", False), ("2026-12-01T08:12:30", False)])
def test_stamp_parses_iso_utc_only(text, ok):
    t = history.parse_stamp(text)
    assert (t is not None) == ok
    if text == "2026-12-01T08:12:30Z":
        # 2026-12-01 is day 20788 since 1970-01-01 (365 * 56 + 14 leap days)
        assert t == 20788 * 86400 + 8 * 3600 + 12 * 60 + 30


def test_started_utc_line_found_and_bad_ones_rejected_with_line():
    raw = b"# stand simulator\n# started_utc: 2026-12-01T08:12:30Z\ntime_s,voltage_V,temp_C\n"
    t, line = history.started_utc(raw, "S/stability/launch1.csv")
    assert line == 2 and history.format_stamp(t) == "2026-12-01T08:12:30Z"
    assert history.started_utc(b"# nothing\ntime_s\n", "x") == (None, None)
    for bad, ln in ((b"# a\n# started_utc: 2026-12-01T08:12:30+02:00\nt\n", 2),
                    (b"# started_utc 2026-12-01T08:12:30Z\nt\n", 1),
                    (b"# started_utc: 2026-12-01T08:12:30Z\n# started_utc: 2026-12-01T09:"
                     b"00:00Z\nt\n", 2)):
        with pytest.raises(InputError) as e:
            history.started_utc(bad, "S/tumble/OA/T+20/cycle1.csv")
        r = e.value.reasons[0]
        assert (r["file"], r["line"]) == ("S/tumble/OA/T+20/cycle1.csv", ln)


# ------------------------------------------------------------------- order and branches

def _cycle(t, dur=500.0, f="c"):
    return SimpleNamespace(started_utc_s=t, started_utc_line=1, duration_s=dur, file=f)


def test_branch_rule_of_the_archive_format():
    """The branches worked by hand from archive-format.md for a five-setpoint path."""
    T0 = 20.0
    path = [("OA", 20), ("OA", 50), ("OA", 80), ("OA", 50), ("OA", -10), ("OA", -40),
            ("PA", -40), ("PA", 20), ("PA", 80)]
    tumble = [((m, sp), [_cycle(1000.0 * i, f=f"{m}{sp}")]) for i, (m, sp) in enumerate(path)]
    # the dict of runs has one entry per (mount, setpoint): OA 50 visited twice is not a
    # real archive; keep the second visit out of the runs and use a launch instead below
    tumble = [x for i, x in enumerate(tumble) if i != 3]
    launch = {"file": "L1", "started_utc_s": 3000.0, "started_utc_line": 1, "duration_s": 500.0}
    hist, reasons = history.order(tumble, [launch], None, T0)
    assert reasons == [] and hist["known"]
    # 20 before leaving T0: neither; 50, 80 approached from below: heating; launch at T0
    # after 80 (cooling); -10, -40 from above: cooling; PA -40 after -40 stays cooling;
    # 20 and 80 from below: heating
    assert hist["branches"] == {("OA", 20): "neither", ("OA", 50): "heating",
                                ("OA", 80): "heating", ("OA", -10): "cooling",
                                ("OA", -40): "cooling", ("PA", -40): "cooling",
                                ("PA", 20): "heating", ("PA", 80): "heating"}
    # one tumble run without a time: the order is unknown, no branch is claimed
    tumble[2] = (tumble[2][0], [_cycle(None)])
    hist, _ = history.order(tumble, [], None, T0)
    assert not hist["known"] and hist["branches"] == {}


def test_ramp_in_the_path_leaves_the_item_on_its_last_legs_branch():
    tumble = [(("OA", 20), [_cycle(10000.0)]), (("OA", 80), [_cycle(20000.0)])]
    ramp = {"file": "R", "started_utc_s": 0.0, "started_utc_line": 1, "duration_s": 9000.0,
            "ramp_end": (20.0, +1)}
    hist, _ = history.order(tumble, [], ramp, 20.0)
    assert hist["branches"] == {("OA", 20): "heating", ("OA", 80): "heating"}


def test_overlapping_runs_rejected_naming_the_later_file_and_line():
    tumble = [(("OA", 20), [_cycle(0.0, 600.0, "a1"), _cycle(700.0, 600.0, "a2")]),
              (("OA", 80), [_cycle(1200.0, 600.0, "b1")])]      # starts before a2 ends
    _, reasons = history.order(tumble, [], None, 20.0)
    assert [(r["file"], r["line"]) for r in reasons] == [("b1", 1)]
    assert "a2" in reasons[0]["message"] and "overlap" in reasons[0]["message"]
    tumble = [(("OA", 20), [_cycle(0.0, 600.0, "a1"), _cycle(500.0, 600.0, "a2")])]
    _, reasons = history.order(tumble, [], None, 20.0)
    assert [(r["file"], r["line"]) for r in reasons] == [("a2", 1)]


def _lot(tmp_path, stand, seed=5, name="L", truth=None):
    truths = simulate.write_lot(tmp_path, name, 1, seed=seed, stand=stand, truth=truth)
    meta = lot_reader.load_lot(tmp_path / name)
    return meta, truths[meta["serials"][0]["serial"]]


def test_bad_and_overlapping_started_utc_in_an_archive_reject_the_serial(tmp_path):
    meta, _ = _lot(tmp_path, HIST)
    s = meta["serials"][0]["serial"]
    f = tmp_path / "L" / s / "tumble" / "PA" / "T+80" / "cycle2.csv"
    good = f.read_text()
    f.write_text(good.replace("# started_utc: 2026-12-01T", "# started_utc: 2026-12-1T", 1))
    with pytest.raises(InputError) as e:
        measure(tmp_path / "L", meta, meta["serials"][0], CFG)
    assert [(r["file"], r["line"]) for r in e.value.reasons] == [
        (f"{s}/tumble/PA/T+80/cycle2.csv", 1)]
    # PA T+80 cycle 2 stamped at the start of OA T+20 cycle 1: overlapping runs
    first = (tmp_path / "L" / s / "tumble" / "OA" / "T+20" / "cycle1.csv").read_text()
    f.write_text(first.splitlines()[0] + "\n" + good.split("\n", 1)[1])
    with pytest.raises(InputError) as e:
        measure(tmp_path / "L", meta, meta["serials"][0], CFG)
    bad = [(r["file"], r["line"]) for r in e.value.reasons]
    # the PA +80 run now starts with OA +20 (its cycle 2 first): named by file and line
    assert (f"{s}/tumble/PA/T+80/cycle2.csv", 1) in bad
    assert all("overlap" in r["message"] for r in e.value.reasons)


# ---------------------------------------------------- the correction, exact and recovered

def _solved(tmp_path, stand, name):
    meta, tr = _lot(tmp_path, stand, name=name)
    cond = measure_steps.conditions(meta, meta["serials"][0])
    data = measure_steps.ingest_serial(tmp_path / name, meta, cond, CFG)
    runs, reasons, _, _ = measure_steps.solve_runs(data.tumble, cond, CFG)
    assert not reasons
    hist, reasons = hysteresis_steps.history_step(data, cond, CFG)
    assert not reasons
    return runs, hist, cond, tr


def test_correction_by_half_hT_recovers_the_no_hysteresis_runs_exactly(tmp_path):
    """Same draws with and without hysteresis in the runs: -+hT/2 by branch is the difference.

    Noise and all: the simulator's hysteresis is a deterministic bias shift, so the
    corrected runs must equal the runs without hysteresis to the files' digits.
    """
    runs_h, hist, cond, tr = _solved(tmp_path, HIST, "H")
    runs_0, _, _, _ = _solved(tmp_path, {**HIST, "hysteresis_in_runs": False}, "N")
    assert hist["known"]
    corr = hysteresis_steps.correct_runs(runs_h, hist, {"signed_width_g": tr["hT_g"]},
                                         cond.gamma)
    raw_h = {(r["mount"], r["setpoint_C"]): r["lsq"]["coeffs"] for r in runs_h}
    moved = 0
    for a, b in zip(corr, runs_0):
        ca, cb = a["lsq"]["coeffs"], b["lsq"]["coeffs"]
        for key in cb:
            assert ca[key] == pytest.approx(cb[key], abs=2e-9), (a["mount"], a["setpoint_C"])
        moved += abs(raw_h[(a["mount"], a["setpoint_C"])]["K0"] - cb["K0"]) > 1e-4
    assert moved == 5      # every run but OA +20 (neither branch) carried hT/2 * K1
    tm_c = tumble_runs.temperature_models(corr, cond.T0_C)
    tm_0 = tumble_runs.temperature_models(runs_0, cond.T0_C)
    for key in ("value_at_T0", "slope_above", "slope_below"):
        # to the 10 nV digit of the files (~1e-8 g a reading, ~1e-10 g in a run mean)
        assert tm_c["k0"][key] == pytest.approx(tm_0["k0"][key], abs=1e-9)


def _evaluated(tmp_path, stand, name, truth=None, seed=5):
    meta, tr = _lot(tmp_path, stand, seed=seed, name=name, truth=truth)
    rec = measure(tmp_path / name, meta, meta["serials"][0], CFG)
    cfg = {**CFG, "uncertainty": {**CFG["uncertainty"], "mc_draws": 2000}}
    ev = evaluate(rec, meta, cfg, "t", "0" * 64)
    st = {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **stand}
    return ev, simulate_truth.reported_truth(tr, st)


@pytest.mark.parametrize("seed", [5, 6])
def test_known_order_recovers_k0_and_lambdaT_without_the_worst_pattern(tmp_path, seed):
    stand = {**HIST, "ramp": True, "ramp_rates_C_per_min": [1.0, 0.5],
             "thermal_lag_s": 120.0, "lot_uncertainty": {
                 "head_angle_arcsec": 2.0, "voltmeter_pct_of_reading": 0.0035,
                 "voltmeter_pct_of_range": 0.0005, "voltmeter_range_V": 10,
                 "temperature_C": 0.1, "level_arcsec": 2.0}}
    known, t = _evaluated(tmp_path, stand, "K", seed=seed)
    # the same chamber path, the files without started_utc
    path = simulate.history_events({**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **stand})
    unknown, _ = _evaluated(tmp_path, {**stand, "started_utc": False, "history_order": path},
                            "U", seed=seed)
    c, cu = known.results["coefficients"], unknown.results["coefficients"]
    assert abs(c["k0"]["value"] - t["k0"]) <= 6e-6
    for k in ("lambdaT1", "lambdaT2"):
        assert abs(c[k]["value"] - t[k]) <= max(0.3e-6, c[k]["U"] / 2), k
    keys = {b["key"] for b in known.budget["budget"]["k0"]}
    assert "hysteresis" not in keys and "hysteresis_correction" in keys
    assert "hysteresis" in {b["key"] for b in unknown.budget["budget"]["k0"]}
    # unknown order: the hysteresis is covered (U(lambdaT) several times wider), not removed
    assert cu["lambdaT1"]["U"] > 3 * c["lambdaT1"]["U"]
    th = known.results["thermal_history"]
    assert th["order_known"] and th["corrected"]
    assert [r["branch"] for r in th["runs"] if r["kind"] == "tumble"] == [
        "neither", "heating", "cooling", "heating", "heating", "cooling"]
    assert unknown.results.get("thermal_history") is None


# ------------------------------------------------------------------------ thermal lag

def _ramp(stand, seed=0, noise=True):
    st = {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **stand}
    if not noise:
        st = {**st, "noise_g": 0.0, "temp_noise_C": 0.0}
    tr = simulate.DEFAULT_TRUTH
    txt = simulate.thermal_ramp_csv(tr, st, 1000.0, np.random.default_rng(seed))
    a = np.loadtxt(txt.splitlines(), delimiter=",", skiprows=1)
    t, V, T = a.T

    def to_bias(T_C):   # the output in g with the true K1 at temperature T_C
        return V / 1000.0 * 1e3 / (tr["K1_mA_per_g"] * (1 + 1e-6 * simulate.hinge(
            np.asarray(T_C) - 20.0, tr["betaT1_ppm_per_degC"], tr["betaT2_ppm_per_degC"])))
    return t, to_bias(T), T, tr, to_bias


def test_item_temperature_is_the_first_order_lag_of_the_simulator():
    """Two implementations of the same exact solution (IIR filter, step loop) agree."""
    st = {**simulate.DEFAULT_STAND, "ramp_rates_C_per_min": [2.0, 1.5]}
    t, T = simulate.ramp_temperature_profile(st)
    from accelcal.science import hysteresis

    y = hysteresis.item_temperature(t, T, 120.0)
    assert np.max(np.abs(y - simulate.lagged(t, T, 120.0))) < 1e-9
    # on a steady ramp the item is r * tau behind: 2 degC/min * 120 s = 4 degC
    i = np.searchsorted(t, 1500.0)
    assert T[i] - y[i] == pytest.approx(4.0, abs=1e-4)    # start transient 4 e^(-12.5)
    assert np.array_equal(hysteresis.item_temperature(t, T, 0.0), T)


@pytest.mark.parametrize("lag_s", [0.0, 120.0])
def test_lag_estimated_from_a_ramp_at_two_rates(lag_s):
    from accelcal.science import hysteresis

    cfg = CFG["hysteresis"]
    t, b, T, tr, to_bias = _ramp({"ramp_rates_C_per_min": [1.0, 0.5], "thermal_lag_s": lag_s})
    est = hysteresis.estimate_lag(t, b, T, cfg, to_bias)
    assert est is not None and est["rates_C_per_min"] == [0.5, 1.0]
    assert abs(est["tau_s"] - lag_s) <= max(3 * est["u_tau_s"], 3.0)
    hy = hysteresis.hysteresis_with_lag(t, b, T, 20.0, cfg, to_bias)
    # within the max-of-noise bias of the widest separation (a few noise_g)
    assert hy["width_g"] == pytest.approx(tr["hT_g"], abs=3 * hy["noise_g"] + 1e-6)
    if lag_s:
        # uncorrected, the lag closes the loop by lambdaT*tau*(r1 + r2): 80 ug for the
        # widest pair (both legs at 0.5 degC/min, lambdaT ~ -40 ug/degC)
        plain = hysteresis.hysteresis(t, b, T, 20.0, cfg)
        assert plain["width_g"] < tr["hT_g"] - 50e-6
        assert hy["lag"]["effect_g"] > 50e-6


def test_lag_at_one_rate_is_the_configured_one_and_covered_by_U(tmp_path):
    """One rate: tau is the configured 0 s +- 120 s; U(hT) must cover a real 120 s lag."""
    stand = {**FAST, "ramp": True, "thermal_lag_s": 120.0}
    ev, _ = _evaluated(tmp_path, stand, "R")
    hT = ev.results["coefficients"]["hT"]
    truth = simulate.DEFAULT_TRUTH["hT_g"]
    assert abs(hT["value"] - truth) > 80e-6            # the lag is not removed ...
    assert abs(hT["value"] - truth) <= hT["U"]         # ... but it is in U
    src = [b["source"] for b in ev.budget["budget"]["hT"]]
    assert any("thermal lag" in s for s in src)


def test_simulator_writes_a_consistent_history(tmp_path):
    stand = {**HIST, "ramp": True}
    meta, tr = _lot(tmp_path, stand)
    s = meta["serials"][0]["serial"]
    files = sorted((tmp_path / "L" / s).rglob("*.csv"))
    stamps = {}
    for f in files:
        t, line = history.started_utc(f.read_bytes(), f.name)
        assert line == 1, f
        stamps[f.relative_to(tmp_path / "L" / s).as_posix()] = t
    # launches first, then OA +20, +80, -40, PA ..., the ramp last (history_events)
    order = sorted(stamps, key=stamps.get)
    assert order[0] == "stability/launch1.csv" and order[-1] == "thermal/ramp.csv"
    runs = [p.split("/")[1:3] for p in order if p.startswith("tumble") and "cycle1" in p]
    assert runs == [["OA", "T+20"], ["OA", "T+80"], ["OA", "T-40"], ["PA", "T+20"],
                    ["PA", "T+80"], ["PA", "T-40"]]
    # the branches the simulator applied are those the spec's rule gives for that path
    assert tr["branches"] == {("OA", 20): 0.0, ("OA", 80): -1.0, ("OA", -40): 1.0,
                              ("PA", 20): -1.0, ("PA", 80): -1.0, ("PA", -40): 1.0}


# ------------------------------------------------------------- through the product

@pytest.mark.slow
def test_snakemake_lot_with_history_into_pdfs(tmp_path):
    """A simulated lot with started_utc, hysteresis in the runs and a lagging item,
    through Snakemake into results.json (schema-valid) and certificate PDFs that print
    the branches."""
    import json
    import subprocess
    import sys

    import jsonschema
    from pypdf import PdfReader

    stand = {"launches_s": [300, 300, 900], "ramp": True, "hysteresis_in_runs": True,
             "setpoint_order": [20, 80, -40], "started_utc": True,
             "ramp_rates_C_per_min": [1.0, 0.5], "thermal_lag_s": 120.0}
    truths = simulate.write_lot(tmp_path / "archive", "LHIST-1", 2, seed=31, stand=stand)
    p = subprocess.run(snakemake_cmd(tmp_path / "archive", tmp_path / "results", snakemake=[
        sys.executable, str(ROOT / "scripts" / "run_snakemake.py")]), cwd=ROOT,
        capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / "results" / "LHIST-1"
    assert json.loads((out / "rejected.json").read_text()) == []
    from _contracts import spec_schema_with_additions

    schema = spec_schema_with_additions("results.schema.json")
    st = {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **stand}
    for serial, tr in truths.items():
        res = json.loads((out / serial / "results.json").read_text())
        jsonschema.validate(res, schema)
        t = simulate_truth.reported_truth(tr, st)
        assert abs(res["coefficients"]["k0"]["value"] - t["k0"]) <= 6e-6
        th = res["thermal_history"]
        assert th["order_known"] and th["corrected"]
        assert th["thermal_lag"]["tau_s"] == pytest.approx(120.0, abs=6.0)
        text = "".join(pg.extract_text() for pg in PdfReader(out / serial /
                                                               "certificate.pdf").pages)
        assert "Thermal history" in text and "neither" in text and "cooling" in text


def test_worst_pattern_only_on_the_runs_of_unknown_branch(tmp_path):
    """Sources on a mixed record: the two-point term acts on the unknown runs only, the
    correction's u(hT) on the corrected runs on a branch only (never on 'neither')."""
    from accelcal.uncertainty import budget_sources
    from accelcal.uncertainty.mc_problem import Problem
    from accelcal.uncertainty.propagation import Effects

    runs, hist, cond, tr = _solved(tmp_path, HIST, "M")
    corr = hysteresis_steps.correct_runs(runs, hist, {"signed_width_g": tr["hT_g"]},
                                         cond.gamma)
    # the PA runs as if their order were unknown (no correction made)
    mixed = [r if r["mount"] == "OA" else
             {k: v for k, v in r.items() if not k.startswith("hysteresis_")}
             for r in corr]
    P = Problem(mixed, cond.gamma, cond.R_ohm, cond.T0_C)
    src = budget_sources.hysteresis_sources(P, {"hT_g": 3e-4, "hT_u_g": 1e-5},
                                            budget_sources.Source, Effects)
    assert set(src) == {"hysteresis", "hysteresis_correction"}
    assert src["hysteresis"].shape == (3,)           # the PA setpoints -40, 20, 80
    x = np.ones((1, 3))
    dB = src["hysteresis"].effects(x).dB[:, 0, 0]
    is_pa = np.array([r["mount"] == "PA" for r in mixed])
    assert np.all(dB[~is_pa] == 0) and np.all(dB[is_pa] != 0)
    dBc = src["hysteresis_correction"].effects(np.ones((1, 1))).dB[:, 0, 0]
    K1 = P.beta_s[:, 1]
    # OA: +20 neither (0), +80 heating (+e/2), -40 cooling (-e/2); PA: nothing
    want = {("OA", 20): 0.0, ("OA", 80): 0.5, ("OA", -40): -0.5}
    for i, r in enumerate(mixed):
        assert dBc[i] == pytest.approx(want.get((r["mount"], r["setpoint_C"]), 0.0) * K1[i])


def test_noise_free_lagged_ramp_gives_the_loop_width_with_the_items_K1():
    """Noise free, lag known: hT against the item's temperature, the output converted with
    K1 at the item's temperature, is the simulator's saturated width (to 0.5 ug); with K1
    at the sensor's temperature it would be off by 2 * k0 * betaT * r * tau (~6 ug)."""
    from accelcal.science import hysteresis

    cfg = {**CFG["hysteresis"], "thermal_lag_s": 120.0}
    t, b, T, tr, to_bias = _ramp({"thermal_lag_s": 120.0}, noise=False)
    hy = hysteresis.hysteresis_with_lag(t, b, T, 20.0, cfg, to_bias)
    assert hy["lag"]["source"].startswith("configured")
    assert hy["width_g"] == pytest.approx(tr["hT_g"], abs=0.5e-6)
    wrong = hysteresis.hysteresis(t, b, T, 20.0, cfg,
                                  bin_temp_C=hysteresis.item_temperature(t, T, 120.0))
    assert abs(wrong["width_g"] - tr["hT_g"]) > 4e-6
