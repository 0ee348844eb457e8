"""Trends across lots (SPC): statistics per lot, control limits from the lots before,
Western Electric rules, trends.csv / trends.html, and the Snakemake rule."""
import csv
import io
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from _shared import snakemake_cmd

from accelcal import simulate
from accelcal.issuance import trends
from accelcal.run.job_files import atomic_write

ROOT = Path(__file__).resolve().parents[1]
K1_COL = "K1_mean_mA_per_g"

# a process: lot means of K1 vary by 0.3 % of K1 between lots, serials by 1.5 % within
K1, K1_BETWEEN, K1_WITHIN = 1.30, 0.004, 0.02


def lot_rows(rng, n=12, k1_factor=1.0, n_rejected=0, n_fail=0):
    """lot-summary.csv rows of one simulated lot (what runner.lot_summary writes)."""
    lot_k1 = rng.normal(K1, K1_BETWEEN)
    rows = []
    for j in range(n):
        rows.append({"serial": f"AL15-{j:05d}", "status": "accepted",
                     "verdict": "fail" if j < n_fail else "pass",
                     "K1_mA_per_g": repr(float(rng.normal(lot_k1, K1_WITHIN) * k1_factor)),
                     "k0_g": repr(float(rng.normal(1e-3, 2e-4))),
                     "betaT1_ppm_per_degC": repr(float(rng.normal(40.0, 6.0))),
                     "k0L_g": repr(float(abs(rng.normal(1e-5, 2e-6))))})
    for j in range(n_rejected):
        rows.append({"serial": f"AL15-9{j:04d}", "status": "rejected", "verdict": "",
                     "K1_mA_per_g": "", "k0_g": "", "betaT1_ppm_per_degC": "", "k0L_g": ""})
    return rows


def history(rng, n_lots=12, shifted=None, factor=1.10):
    """Statistics of ``n_lots`` lots of 12 serials, tested a day apart; lot ``shifted``
    has every K1 multiplied by ``factor``."""
    return [trends.lot_statistics(f"L{i:03d}", f"2026-10-{i + 1:02d}",
                                  lot_rows(rng, k1_factor=factor if i == shifted else 1.0))
            for i in range(n_lots)]


# --- the statistics of a lot ----------------------------------------------------------------

def test_lot_statistics_counts_yield_mean_and_sd():
    rng = np.random.default_rng(3)
    rows = lot_rows(rng, n=10, n_rejected=2, n_fail=3)
    s = trends.lot_statistics("LX", "2026-11-02", rows)
    assert (s["serials_listed"], s["serials_accepted"], s["serials_pass"]) == (12, 10, 7)
    assert s["yield_pct"] == pytest.approx(100 * 7 / 12)          # pass / listed
    k1 = [float(r["K1_mA_per_g"]) for r in rows if r["status"] == "accepted"]
    assert s["K1_mean_mA_per_g"] == pytest.approx(sum(k1) / 10, rel=1e-14)
    m = sum(k1) / 10
    assert s["K1_sd_mA_per_g"] == pytest.approx(math.sqrt(sum((x - m) ** 2 for x in k1) / 9),
                                                rel=1e-12)
    whole = trends.lot_statistics("LY", "", [{"serial": "(whole lot)", "status": "rejected"}])
    assert whole["serials_listed"] == 0 and whole["K1_mean_mA_per_g"] is None


def test_csv_has_one_row_per_lot_in_test_date_order_with_unit_columns():
    rng = np.random.default_rng(4)
    stats = history(rng, n_lots=6)
    shuffled = [stats[i] for i in (3, 0, 5, 1, 4, 2)]
    shuffled[0] = {**shuffled[0], "lot": "Z-first-by-date", "test_date": "2026-09-30"}
    rows, _ = trends.trends(shuffled)
    text = trends.csv_text(rows)
    table = list(csv.DictReader(io.StringIO(text)))
    assert list(table[0]) == [
        "lot", "test_date", "serials_listed", "serials_accepted", "serials_pass", "yield_pct",
        "K1_mean_mA_per_g", "K1_sd_mA_per_g", "k0_mean_g", "k0_sd_g",
        "betaT1_mean_ppm_per_degC", "betaT1_sd_ppm_per_degC", "k0L_mean_g", "k0L_sd_g", "flags"]
    assert [r["lot"] for r in table] == ["Z-first-by-date"] + [f"L{i:03d}" for i in
                                                               (0, 1, 2, 4, 5)]
    dates = [r["test_date"] for r in table]
    assert dates == sorted(dates)
    # full precision survives the CSV
    assert float(table[1][K1_COL]) == stats[0][K1_COL]


# --- Western Electric rules on exact patterns -----------------------------------------------

def pts_of(zs):
    return [{"z": z, "rules": []} for z in zs]


@pytest.mark.parametrize("zs, rules", [
    ([0.1, 3.2], ["WE1"]),
    ([0.1, -3.01], ["WE1"]),
    ([0.1, 2.99], []),
    ([2.5, 0.3, 2.2], ["WE2"]),
    ([-2.5, 0.3, 2.2], []),               # not on the same side
    ([2.5, -2.5, 2.2], ["WE2"]),          # 2 of 3 on the + side
    ([0.0, 2.5, 1.9], []),                # the last point itself must be beyond 2 sigma
    ([1.5, 1.2, 0.2, 1.1, 1.3], ["WE3"]),
    ([1.5, 1.2, -0.2, 0.9, 1.3], []),     # only 3 of 5 beyond 1 sigma
    ([0.2] * 8, ["WE4"]),
    ([0.2] * 7, []),
    ([0.2] * 4 + [-0.1] + [0.2] * 3, []),
    ([0.2] * 3 + [None] + [0.2] * 4, []),  # a lot without limits breaks the run
    ([2.4, 2.6, 3.5], ["WE1", "WE2"]),     # WE3 needs five judged lots
])
def test_western_electric_rules(zs, rules):
    pts = pts_of(zs)
    assert trends._rules_at(pts, len(pts) - 1) == rules


def test_no_limits_before_min_baseline_lots():
    pts = trends.control_chart([1.0, 1.1, 0.9, 1.05, 50.0, 0.95, 1.02], min_baseline=5)
    assert all(p["limits"] is None and p["z"] is None for p in pts[:5])
    assert pts[5]["limits"] is not None and pts[5]["n_baseline"] == 5
    # the first 5 lots are the baseline even though one is wild: unjudged lots can't fire
    assert all(not p["rules"] for p in pts[:5])


def test_limits_come_from_the_lots_before_not_the_lot_itself():
    base = [1.0, 1.2, 0.8, 1.1, 0.9]
    a = trends.control_chart(base + [1.0])[5]
    b = trends.control_chart(base + [100.0])[5]
    assert a["centre"] == b["centre"] == pytest.approx(1.0)
    assert a["limits"] == b["limits"]
    assert "WE1" in b["rules"] and not a["rules"]


def test_rule_1_lot_is_left_out_of_later_baselines():
    vals = [1.0, 1.2, 0.8, 1.1, 0.9, 1.0, 30.0, 1.05]
    pts = trends.control_chart(vals)
    assert "WE1" in pts[6]["rules"]
    assert pts[7]["n_baseline"] == 6 and pts[7]["centre"] == pytest.approx(np.mean(vals[:6]))


def test_zone_scores_keep_normal_false_alarm_rates_with_few_baseline_lots():
    """With 5..11 baseline lots, P(|z| > 2) stays that of a normal (4.55 %); plain
    3-sigma limits from so few lots would give ~8-12 % (the baseline's own error)."""
    rng = np.random.default_rng(11)
    z = []
    for _ in range(400):
        z += [p["z"] for p in trends.control_chart(list(rng.normal(5.0, 0.3, 12)))
              if p["z"] is not None]
    z = np.array(z)
    assert z.size == 400 * 7
    beyond2 = np.mean(np.abs(z) > 2)
    assert 0.033 < beyond2 < 0.059, beyond2         # 4.55 % +- 3.3 binomial sd
    assert abs(np.mean(z)) < 0.06 and 0.93 < np.std(z) < 1.07


# --- the property the issue asks for ---------------------------------------------------------

def test_lot_with_k1_mean_10_percent_off_is_flagged_on_that_lot():
    rng = np.random.default_rng(12)
    after, n_after = 0, 0
    for trial in range(40):
        shifted = int(rng.integers(6, 12))
        rows, charts = trends.trends(history(rng, shifted=shifted))
        hit = rows[shifted]
        assert f"WE1:{K1_COL}" in hit["flags"], (trial, hit)
        assert all(f"WE1:{K1_COL}" not in r["flags"] for r in rows[:shifted])
        # the shifted lot does not enter the baseline: the lots after it are judged as
        # before, at the in-control rate of rule 1 (0.27 %), not flagged wholesale
        after += sum(f"WE1:{K1_COL}" in r["flags"] for r in rows[shifted + 1:])
        n_after += len(rows) - shifted - 1
    assert n_after > 50 and after <= 3, (after, n_after)


def test_stable_series_is_not_flagged():
    """Stable process: the K1-mean chart of a 12-lot history stays clean in >= 90 % of
    histories (the in-control rate of rules 1-4 on 7 judged lots is ~96 %), and no
    history flags rule 1 on more than one lot."""
    rng = np.random.default_rng(13)
    n, flagged = 200, 0
    for _ in range(n):
        rows, charts = trends.trends(history(rng))
        k1_flags = [r for r in rows if K1_COL in r["flags"]]
        flagged += bool(k1_flags)
        assert sum(f"WE1:{K1_COL}" in r["flags"] for r in rows) <= 1
    assert flagged / n <= 0.10, flagged


def test_a_small_shift_within_the_spread_is_not_flagged_by_rule_1():
    """Control: half a between-lot sigma of the lot means is no out-of-control lot."""
    rng = np.random.default_rng(14)
    n_we1 = 0
    for _ in range(100):
        rows, _ = trends.trends(history(rng, shifted=9, factor=1 + 0.5 * K1_BETWEEN / K1))
        n_we1 += f"WE1:{K1_COL}" in rows[9]["flags"]
    assert n_we1 <= 5


# --- files -----------------------------------------------------------------------------------

def write_summaries(root, stats_rows):
    paths = []
    for lot, rows in stats_rows.items():
        p = root / lot / "lot-summary.csv"
        p.parent.mkdir(parents=True)
        with p.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["serial", "status", "verdict", "K1_mA_per_g",
                                               "k0_g", "betaT1_ppm_per_degC", "k0L_g"])
            w.writeheader()
            w.writerows(rows)
        paths.append(p)
    return paths


def test_write_trends_files(tmp_path):
    rng = np.random.default_rng(15)
    lots = {f"L{i:03d}": lot_rows(rng, k1_factor=1.1 if i == 8 else 1.0) for i in range(10)}
    paths = write_summaries(tmp_path, lots)
    dates = {lot: f"2026-10-{i + 1:02d}" for i, lot in enumerate(lots)}
    trends.write_trends(paths, dates, tmp_path / "trends.csv", tmp_path / "trends.html",
                        write=atomic_write)
    table = list(csv.DictReader((tmp_path / "trends.csv").open()))
    assert [r["lot"] for r in table] == list(lots)
    assert [r["flags"] != "" for r in table].count(True) >= 1
    assert f"WE1:{K1_COL}" in table[8]["flags"]
    html = (tmp_path / "trends.html").read_text()
    for lot in lots:
        assert f'href="{lot}/lot-summary.html"' in html
    assert html.count("<svg") == 8                        # mean and sd of 4 coefficients
    assert "K1 mean, mA/g" in html and "lot, in test-date order" in html
    assert "http" not in html.replace('xmlns="http://www.w3.org/2000/svg"', "")


# --- Snakemake rule ------------------------------------------------------------------------

def run_snakemake(archive, results, *extra):
    return subprocess.run(snakemake_cmd(archive, results, *extra),
                          cwd=ROOT, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_rule_writes_trends_and_a_lot_rerun_updates_them(tmp_path):
    arch, res = tmp_path / "archive", tmp_path / "results"
    stand = {"launches_s": [300, 300, 900], "ramp": False}
    for i in range(2):
        simulate.write_lot(arch, f"LW-{i}", n_serials=1, seed=40 + i, stand=stand)
    p = run_snakemake(arch, res)
    assert p.returncode == 0, p.stderr[-3000:]
    table = list(csv.DictReader((res / "trends.csv").open()))
    assert [r["lot"] for r in table] == ["LW-0", "LW-1"]
    assert [r["serials_listed"] for r in table] == ["1", "1"]
    html_mtime = (res / "trends.html").stat().st_mtime_ns
    # no-op rerun: nothing to do, trends untouched
    p = run_snakemake(arch, res, "--dry-run")
    assert p.returncode == 0 and "Nothing to be done" in p.stdout + p.stderr, p.stdout
    # one lot rerun (a serial is removed from its lot.yaml) updates its row
    y = arch / "LW-1" / "lot.yaml"
    text = y.read_text()
    y.write_text(text.replace("serials:", "serials:\n  - {serial: AL15-99999, "
                              "sense_resistor_ohm: 100.0}", 1))
    time.sleep(0.01)
    p = run_snakemake(arch, res)
    assert p.returncode == 0, p.stderr[-3000:]
    table = list(csv.DictReader((res / "trends.csv").open()))
    assert [r["serials_listed"] for r in table] == ["1", "2"]
    assert table[1]["serials_accepted"] == "1"
    assert (res / "trends.html").stat().st_mtime_ns != html_mtime


def _reg_rows(res):
    from accelcal.issuance import register
    with register.Register(res / ".accelcal" / "register.sqlite") as r:
        return [(e["certificate_id"], e["content_sha256"], e["pdf_sha256"]) for e in r.entries()]


@pytest.mark.slow
def test_trends_are_the_issue_jobs_remade_when_deleted_and_a_trends_fault_fails_loudly(tmp_path):
    """The trends are written by the issue job (one interpreter less at the end of a run):
    deleted, they are remade byte-identical with no new revision; a fault in them (here a
    broken trends template) fails the run with the traceback in issue.log, leaves no trends
    file and no new register row, and the next run with the good template writes them
    again.  Run from a copy of the repository (Snakemake keeps its metadata per working
    directory), whose template the test can break."""
    import os
    import shutil

    copy = tmp_path / "repo"
    copy.mkdir()
    for name in ("Snakefile", "scripts", "workflow", "templates", "config", "profiles",
                 "README.md", "VERSION"):
        src = ROOT / name
        (shutil.copytree(src, copy / name, ignore=shutil.ignore_patterns("__pycache__"))
         if src.is_dir() else shutil.copy2(src, copy / name))
    arch, res = tmp_path / "archive", tmp_path / "results"
    simulate.write_lot(arch, "LX-0", n_serials=1, seed=44,
                       stand={"launches_s": [300, 300, 900], "ramp": False})

    def run():
        return subprocess.run(snakemake_cmd(arch, res), cwd=copy,
                              capture_output=True, text=True, timeout=900,
                              env={**os.environ, "PYTHONPATH": str(copy / "scripts")})

    p = run()
    assert p.returncode == 0, p.stderr[-3000:]
    first = {n: (res / n).read_bytes() for n in ("trends.csv", "trends.html")}
    rows = _reg_rows(res)
    assert len(rows) == 1
    (res / "trends.html").unlink()
    p = run()
    assert p.returncode == 0, p.stderr[-3000:]
    assert {n: (res / n).read_bytes() for n in first} == first
    assert _reg_rows(res) == rows
    t = copy / "templates" / "trends.html.j2"
    good = t.read_text()
    t.write_text(good + "\n{% if %}\n")              # the code changed: every job reruns
    p = run()
    assert p.returncode != 0
    log = (res / ".accelcal" / "logs" / "issue.log").read_text()
    assert "Traceback (most recent call last)" in log and "TemplateSyntaxError" in log
    assert not (res / "trends.csv").exists() and not (res / "trends.html").exists()
    assert (res / "LX-0" / "lot-summary.csv").exists()
    assert _reg_rows(res) == rows                      # re-verified, nothing new issued
    t.write_text(good)
    p = run()
    assert p.returncode == 0, p.stderr[-3000:]
    assert (res / "trends.csv").read_bytes() == first["trends.csv"]
    assert (res / "trends.html").read_bytes() == first["trends.html"]
    assert _reg_rows(res) == rows
