"""Byte-identical data files are found whichever batch job each serial lands in.

A batch job's lot metadata lists only its own serials; the copy check
(archive.identical_files) must still compare a serial's files with every serial
of the lot that has data, or a copy between two serials of different batches
(250 serials a job by default) would never be flagged, and a flag would come and
go with the grouping.  Run through Snakemake with one serial per batch job.
"""
from __future__ import annotations

import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import jsonschema
import pytest
from _contracts import spec_schema
from _shared import snakemake_cmd, suite_config

from accelcal import simulate
from accelcal.run import batch_job, batches

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": True}
LOT = "LCOPY-1"


def flags_of(res, serial):
    r = json.loads((res / LOT / serial / "results.json").read_text())
    jsonschema.validate(r, spec_schema("results.schema.json"))
    return [f for f in r["quality_flags"] if f["code"] == "identical_data"]


def copied_lot(tmp_path):
    """A lot of 3 serials listed (a 4th simulated, listed later) whose last serial's folder
    is a copy of the first's, a config of one serial per batch job, and the plan."""
    arch, res = tmp_path / "archive", tmp_path / "results"
    truths = simulate.write_lot(arch, LOT, n_serials=4, seed=4242, stand=FAST_STAND)
    first, middle, last, extra = sorted(truths)
    # lot.yaml lists three of them first; the fourth is added for the rerun below
    R = {s: truths[s]["sense_resistor_ohm"] for s in truths}
    stand = {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **FAST_STAND}

    def list_serials(names):
        (arch / LOT / "lot.yaml").write_text(
            simulate.lot_yaml_text(LOT, [(n, R[n]) for n in names], stand))

    list_serials([first, middle, last])
    # the stand wrote the first serial's recordings into the last serial's folder
    shutil.rmtree(arch / LOT / last)
    shutil.copytree(arch / LOT / first, arch / LOT / last)
    cfgfile = tmp_path / "batch.yaml"
    cfgfile.write_text("batch:\n  serials_per_job: 1\n  min_jobs: 1\n")
    cfg = suite_config()
    cfg["batch"] = {"serials_per_job": 1, "min_jobs": 1}
    return arch, res, (first, middle, last, extra), list_serials, cfgfile, cfg


def test_copy_between_serials_of_different_batches_is_flagged_on_both_in_process(tmp_path):
    """The plan and the batch jobs' work in-process (the Snakemake run is the slow test
    below): each serial in a batch of its own, every batch carries the lot's list of
    serials with data, and the copy is flagged on both serials, not on the third."""
    arch, res, (first, middle, last, _), _, _, cfg = copied_lot(tmp_path)
    p = batches.plan(arch, res, cfg)
    assert [[e["serial"] for _, e in b] for b in p["batches"]] == [[first], [middle], [last]]
    for i in range(3):
        (g,) = batches.batch_groups(p, i)
        assert g["data_serials"] == [first, middle, last]
        batch_job.run_batch([g], cfg, res, log=io.StringIO())
    n_files = sum(1 for _ in (arch / LOT / first).rglob("*.csv"))
    for s, other in ((first, last), (last, first)):
        (f,) = flags_of(res, s)
        assert f"{n_files} data files of {s} are byte-identical to files of serial {other}" \
            in f["message"], f["message"]
    assert flags_of(res, middle) == []


@pytest.mark.slow
def test_copy_between_serials_of_different_batch_jobs_is_flagged_on_both(tmp_path):
    """Through Snakemake, one serial per batch job (3 jobs, then a rerun)."""
    arch, res, (first, middle, last, extra), list_serials, cfgfile, cfg = copied_lot(tmp_path)
    # the plan puts each serial in a batch of its own, and every batch carries the lot
    p = batches.plan(arch, res, cfg)
    assert [[e["serial"] for _, e in b] for b in p["batches"]] == [[first], [middle], [last]]
    for i in range(3):
        (g,) = batches.batch_groups(p, i)
        assert g["data_serials"] == [first, middle, last]

    def run():
        p = subprocess.run(snakemake_cmd(arch, res, configfiles=[cfgfile]),
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-4000:]
        processed = 0
        for lg in (res / ".accelcal" / "logs").glob("batch*.log"):
            for m in re.finditer(r"^batch done: \d+ serials \((\d+) processed", lg.read_text(),
                                 re.M):
                processed += int(m.group(1))
        return processed

    assert run() == 3
    logs = sorted(p.name for p in (res / ".accelcal" / "logs").glob("batch*.log"))
    assert logs == ["batch0.log", "batch1.log", "batch2.log"]

    n_files = sum(1 for _ in (arch / LOT / first).rglob("*.csv"))
    for s, other in ((first, last), (last, first)):
        (f,) = flags_of(res, s)
        assert f["file"].startswith(f"{s}/") and f["line"] is None
        assert f"{n_files} data files of {s} are byte-identical to files of serial {other}" \
            in f["message"], f["message"]
    assert flags_of(res, middle) == []

    # a serial added to the lot: every batch's list of the lot changes, yet only the new
    # serial is processed (the list is not in the other serials' stamps)
    before = {n: (res / LOT / n / "results.json").read_bytes() for n in (first, middle, last)}
    list_serials([first, middle, last, extra])
    for lg in (res / ".accelcal" / "logs").glob("batch*.log"):
        lg.unlink()
    assert run() == 1
    assert {n: (res / LOT / n / "results.json").read_bytes() for n in before} == before
    assert (res / LOT / extra / "certificate.pdf").is_file()


@pytest.mark.slow
def test_a_serial_added_later_as_a_copy_gets_the_older_one_flagged_on_the_next_run(tmp_path):
    """The copy check of a serial sees the serials that exist when it runs: a serial added
    later whose files are copies of an issued one flags the copy at once; the older one,
    unchanged, is recorded for the next run (results/<lot>/<serial>/.twins.json), which
    processes it again: its certificate then flags the copy too (a new revision, the flags
    being in the statement), and the run after that has nothing to do."""
    arch, res = tmp_path / "archive", tmp_path / "results"
    truths = simulate.write_lot(arch, LOT, n_serials=3, seed=77, stand=FAST_STAND)
    a, c, b = sorted(truths)
    R = {s: truths[s]["sense_resistor_ohm"] for s in truths}
    stand = {**simulate.EXTENSIONS, **simulate.DEFAULT_STAND, **FAST_STAND}

    def list_serials(names):
        (arch / LOT / "lot.yaml").write_text(
            simulate.lot_yaml_text(LOT, [(n, R[n]) for n in names], stand))

    def run(*extra):
        p = subprocess.run(snakemake_cmd(arch, res, *extra),
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-4000:]
        return p.stdout + p.stderr

    shutil.rmtree(arch / LOT / b)
    list_serials([a, c])
    run()
    assert flags_of(res, a) == [] and flags_of(res, c) == []
    a_r1 = json.loads((res / LOT / a / "results.json").read_text())["certificate_id"]
    # the stand later writes serial b's folder with a's recordings
    shutil.copytree(arch / LOT / a, arch / LOT / b)
    list_serials([a, c, b])
    run()
    assert len(flags_of(res, b)) == 1 and flags_of(res, a) == []
    assert json.loads((res / LOT / a / ".twins.json").read_text()) == [b]
    assert not (res / LOT / c / ".twins.json").exists()
    run()                                          # the next run: a processed again
    (f,) = flags_of(res, a)
    assert f"are byte-identical to files of serial {b}" in f["message"]
    r = json.loads((res / LOT / a / "results.json").read_text())
    assert r["supersedes"] == a_r1 and r["revision"] == 2
    assert flags_of(res, c) == []
    assert "Nothing to be done" in run("--dry-run")
