"""Faults: the archive is never written, a bad serial never stops the others, a killed run
leaves no half-written output and the next run completes.

We run as root, so permission bits prove nothing: the archive tests compare the
sha256 of every file (and the list of files and folders) before and after, and
an audit hook records every write-type file operation of the process.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from _contracts import spec_schema  # noqa: E402
from _shared import corrupt_first_cycle, snakemake_cmd, suite_config

from accelcal import simulate
from accelcal.ingest import csv_tables
from accelcal.run import issue_job, job_files, serial
from accelcal.science import tumble_runs

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}


def load_cfg():
    return suite_config()


# --- archive never written -------------------------------------------------------------------

_WRITES = []
_RECORD = [None]  # archive root being watched
_WRITE_EVENTS = {"os.remove", "os.rename", "os.replace", "os.mkdir", "os.rmdir", "os.chmod",
                 "os.chown", "os.utime", "os.truncate", "os.link", "os.symlink", "shutil.rmtree",
                 "shutil.copyfile", "shutil.move", "os.chflags", "os.lchmod"}


def _audit(event, args):
    root = _RECORD[0]
    if root is None:
        return
    if event == "open":
        path, mode, flags = (list(args) + [None, None, None])[:3]
        writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or \
            (isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT |
                                                 os.O_TRUNC | os.O_APPEND))
        if writing and isinstance(path, (str, bytes, os.PathLike)):
            _WRITES.append((event, os.fsdecode(path)))
    elif event in _WRITE_EVENTS:
        for a in args:
            if isinstance(a, (str, bytes, os.PathLike)):
                _WRITES.append((event, os.fsdecode(a)))


sys.addaudithook(_audit)


def test_pipeline_on_read_only_archive_changes_nothing(shared_run):
    """The session's shared run (conftest.py) had its archive read-only: lot LRO-1."""
    assert shared_run["archive_after"] == shared_run["archive_before"]   # same files, bytes
    ro = shared_run["readonly"]
    res = shared_run["results"] / ro["lot"]
    assert (res / ro["good"] / "certificate.pdf").exists()
    assert [r["serial"] for r in json.loads((res / "rejected.json").read_text())] == [ro["bad"]]


# --- one bad serial never stops the others ---------------------------------------------------

def test_faulty_serials_do_not_stop_the_others_and_archive_is_not_written(tmp_path,
                                                                          monkeypatch):
    """A software fault in one serial and bad data in another: the third is certified, the
    fault fails the run (nothing registered) and is retried by the next run; only the bad
    data is rejected."""
    arch = tmp_path / "archive"
    truths = simulate.write_lot(arch, "LF-1", n_serials=3, seed=43, stand=FAST_STAND)
    names = list(truths)
    real = serial.measure

    def flaky(lot_dir, meta, entry, cfg):
        if entry["serial"] == names[1]:
            raise ZeroDivisionError("simulated software fault")
        return real(lot_dir, meta, entry, cfg)

    corrupt_first_cycle(arch / "LF-1", names[2])
    out = tmp_path / "results" / "LF-1"
    _WRITES.clear()
    _RECORD[0] = arch  # every write-type file operation is recorded from here
    try:
        with monkeypatch.context() as m:
            m.setattr(serial, "measure", flaky)
            with pytest.raises(job_files.SoftwareFault, match="simulated software fault"):
                issue_job.run_chunk(arch / "LF-1", out, names, load_cfg(), tmp_path / "st.json")
        assert not (tmp_path / "st.json").exists()
        assert not (tmp_path / "results" / "register.sqlite").exists()   # nothing registered
        assert (out / names[0] / "certificate.pdf").exists()
        assert not (out / names[1] / "certificate.pdf").exists()
        # the next run (fault gone) retries the faulty serial; the good one is not redone
        t0 = (out / names[0] / "certificate.pdf").stat().st_mtime_ns
        issue_job.run_chunk(arch / "LF-1", out, names, load_cfg(), tmp_path / "st.json")
        issue_job.lot_summary(arch / "LF-1", out, [tmp_path / "st.json"], load_cfg())
    finally:
        _RECORD[0] = None
    assert (out / names[0] / "certificate.pdf").stat().st_mtime_ns == t0
    # the archive is never written, even in-process
    writes = list(_WRITES)
    assert any(str(out) in p for _, p in writes), "detector saw no output writes"
    a = str(arch.resolve())
    assert [w for w in writes if str(Path(w[1]).resolve()).startswith(a)] == []
    st = {s["serial"]: s for s in json.loads((tmp_path / "st.json").read_text())["serials"]}
    assert [st[n]["status"] for n in names] == ["accepted", "accepted", "rejected"]
    rej = json.loads((out / "rejected.json").read_text())
    jsonschema.validate(rej, spec_schema("rejected.schema.json"))
    assert [r["serial"] for r in rej] == names[2:]
    assert rej[0]["reasons"][0]["file"] == f"{names[2]}/tumble/OA/T+20/cycle1.csv"
    assert not (out / names[2] / "results.json").exists()
    assert not (out / names[2] / "certificate.pdf").exists()
    assert (out / names[1] / "certificate.pdf").exists()


def test_serial_rejected_on_rerun_loses_its_old_certificate(tmp_path):
    """Data corrected the wrong way: an earlier certificate must not survive a rejection."""
    arch = tmp_path / "archive"
    truths = simulate.write_lot(arch, "LF-2", n_serials=1, seed=44, stand=FAST_STAND)
    (s,) = truths
    out = tmp_path / "results" / "LF-2"
    issue_job.run_chunk(arch / "LF-2", out, [s], load_cfg(), tmp_path / "st.json")
    assert (out / s / "certificate.pdf").exists()
    corrupt_first_cycle(arch / "LF-2", s)
    issue_job.run_chunk(arch / "LF-2", out, [s], load_cfg(), tmp_path / "st.json")
    assert json.loads((tmp_path / "st.json").read_text())["serials"][0]["status"] == "rejected"
    assert not (out / s / "certificate.pdf").exists() and not (out / s / "results.json").exists()


# --- a killed run leaves nothing half-written; the next run completes -------------------------

def outputs_are_whole(res):
    """Every certificate.pdf and results.json present is complete and valid."""
    from pypdf import PdfReader

    n = 0
    schema = jsonschema.Draft202012Validator(spec_schema("results.schema.json"))
    for p in res.rglob("certificate.pdf"):
        data = p.read_bytes()
        assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF"), p
        assert len(PdfReader(p).pages) >= 1
        n += 1
    for p in res.rglob("results.json"):
        schema.validate(json.loads(p.read_text()))
    for name in ("rejected.json",):
        for p in res.rglob(name):
            json.loads(p.read_text())
    return n


def remove_own_stale_locks(res):
    """What ``snakemake --unlock`` does after a kill, limited to this run's lock files
    (other Snakemake runs in the same checkout keep theirs)."""
    lockdir = ROOT / ".snakemake" / "locks"
    for f in lockdir.glob("*.lock") if lockdir.is_dir() else []:
        try:
            if str(res) in f.read_text():
                f.unlink()
        except FileNotFoundError:
            pass


def run_and_kill(arch, res, when):
    """Start Snakemake in its own process group; SIGKILL the whole group when ``when()``."""
    p = subprocess.Popen(snakemake_cmd(arch, res), cwd=ROOT, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    try:
        while time.time() - t0 < 300 and p.poll() is None and not when():
            time.sleep(0.02)
        finished = p.poll() is not None
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        finished = True
    p.wait()
    return finished


@pytest.mark.slow
def test_killed_run_leaves_no_half_written_output_and_next_run_completes(tmp_path):
    arch = tmp_path / "archive"
    truths = simulate.write_lot(arch, "LK-1", n_serials=4, seed=45, stand=FAST_STAND)
    res = tmp_path / "results"
    lot_res = res / "LK-1"

    def first_certificate():
        return any(lot_res.glob("*/certificate.pdf"))

    assert not run_and_kill(arch, res, first_certificate), "run ended before it was killed"
    n1 = outputs_are_whole(res)
    assert 1 <= n1 < len(truths)
    assert not (lot_res / "rejected.json").exists()   # the summary never ran
    remove_own_stale_locks(res)

    # second kill: mid-way through the rerun, right after one more certificate
    def one_more():
        return len(list(lot_res.glob("*/certificate.pdf"))) > n1

    run_and_kill(arch, res, one_more)
    outputs_are_whole(res)
    remove_own_stale_locks(res)

    p = subprocess.run(snakemake_cmd(arch, res), cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert outputs_are_whole(res) == len(truths)
    assert json.loads((lot_res / "rejected.json").read_text()) == []
    for s in truths:
        r = json.loads((lot_res / s / "results.json").read_text())
        assert r["serial"] == s


def test_atomic_write_killed_mid_write_keeps_the_old_file(tmp_path):
    """SIGKILL while a new version is being written (here: stuck in fsync, i.e. a slow
    disk): the old file stays whole and the new bytes exist only in a temporary file."""
    target = tmp_path / "certificate.pdf"
    target.write_bytes(b"%PDF-1.7 old complete file %%EOF\n")
    old = target.read_bytes()
    code = ("import os, sys, time;"
            "from accelcal.run.job_files import atomic_write;"
            "os.fsync = lambda fd: (print('syncing', flush=True), time.sleep(120));"
            "atomic_write(sys.argv[1], b'%PDF-1.7 new' + b'x' * (1 << 22))")
    p = subprocess.Popen([sys.executable, "-c", code, str(target)],
                         stdout=subprocess.PIPE, start_new_session=True)
    assert p.stdout.readline() == b"syncing\n"
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert target.read_bytes() == old
    (tmp,) = tmp_path.glob(".certificate.pdf.*.tmp")
    assert tmp.read_bytes().startswith(b"%PDF-1.7 new")


def test_oversized_input_is_a_reason_not_a_crash(tmp_path, monkeypatch):
    from accelcal.archive import lot_reader

    arch = tmp_path / "archive"
    truths = simulate.write_lot(arch, "LF-3", n_serials=1, seed=46, stand=FAST_STAND)
    (s,) = truths
    lot = arch / "LF-3"
    monkeypatch.setattr(tumble_runs.SerialInputs, "max_file_bytes", 20_000)
    big = lot / s / "stability" / "launch3.csv"      # the 900 s launch is the largest file
    assert big.stat().st_size > 20_000
    meta = lot_reader.load_lot(lot)
    with pytest.raises(csv_tables.InputError) as e:
        serial.measure(lot, meta, meta["serials"][0], load_cfg())
    (r,) = e.value.reasons
    assert r["file"] == f"{s}/stability/launch3.csv" and "MiB limit" in r["message"]
