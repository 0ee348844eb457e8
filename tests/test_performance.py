"""Issue 7 machinery: per-serial stamps, WeasyPrint memos, chunking and progress.

The timings themselves are measured by ``make bench`` (scripts/benchmark.py);
these tests check that the speed-ups change nothing but the time.
"""
import json
import pathlib
import subprocess
import sys

import pytest
import yaml

from accelcal import fastrender, runner, simulate, stamps

ROOT = pathlib.Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}
LOT = "LPERF-1"


def load_cfg():
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["register"] = {"enabled": False}
    return cfg


def mtimes(out):
    return {p.parent.name + "/" + p.name: p.stat().st_mtime_ns
            for p in out.glob("*/*") if p.name in ("results.json", "certificate.pdf")}


def run(arch, out, names, cfg, status, capsys):
    calls = []
    runner.run_chunk(arch / LOT, out, names, cfg, status,
                     progress=lambda i, n, name, st, skipped: calls.append((i, n, name, skipped)))
    err = capsys.readouterr().err
    return calls, err


@pytest.fixture(scope="module")
def lot(tmp_path_factory):
    base = tmp_path_factory.mktemp("perf")
    arch = base / "archive"
    truths = simulate.write_lot(arch, LOT, n_serials=2, seed=71, stand=FAST_STAND)
    return base, arch, sorted(truths)


def test_stamps_skip_exactly_the_unchanged_serials(lot, capsys):
    base, arch, names = lot
    out = base / "results" / LOT
    cfg = load_cfg()
    st = base / "st.json"
    calls, err = run(arch, out, names, cfg, st, capsys)
    assert [c[3] for c in calls] == [False, False]          # first run processes both
    assert [c[:3] for c in calls] == [(1, 2, names[0]), (2, 2, names[1])]
    assert "batch done: 2 serials (2 processed, 0 unchanged" in err
    first_status = json.loads(st.read_text())
    t1 = mtimes(out)
    assert len(t1) == 4

    # nothing changed: both skipped, outputs untouched, same chunk status
    calls, err = run(arch, out, names, cfg, st, capsys)
    assert [c[3] for c in calls] == [True, True]
    assert err.count("(unchanged, not reprocessed)") == 2
    assert mtimes(out) == t1
    assert json.loads(st.read_text()) == first_status

    # one input byte of the second serial changes: only that serial is processed
    f = arch / LOT / names[1] / "tumble" / "OA" / "T+20" / "cycle2.csv"
    f.write_bytes(f.read_bytes().replace(b"\n", b"\n# touched\n", 1))
    calls, _ = run(arch, out, names, cfg, st, capsys)
    assert [c[3] for c in calls] == [True, False]
    t2 = mtimes(out)
    assert t2[f"{names[0]}/results.json"] == t1[f"{names[0]}/results.json"]
    assert t2[f"{names[1]}/results.json"] != t1[f"{names[1]}/results.json"]

    # an output removed or altered behind the pipeline's back: that serial is redone
    (out / names[0] / "certificate.pdf").unlink()
    (out / names[1] / "results.json").write_text("{}")
    calls, _ = run(arch, out, names, cfg, st, capsys)
    assert [c[3] for c in calls] == [False, False]
    assert json.loads((out / names[1] / "results.json").read_text())["serial"] == names[1]

    # a setting that changes results (a limit) invalidates every stamp ...
    cfg2 = load_cfg()
    cfg2["limits"][0]["max"] = cfg2["limits"][0]["max"] * 0.5
    calls, _ = run(arch, out, names, cfg2, st, capsys)
    assert [c[3] for c in calls] == [False, False]
    # ... while paths and job sizes do not
    cfg3 = {**cfg2, "archive": "/elsewhere", "results": "/other",
            "batch": {"serials_per_job": 1, "min_jobs": 7}}
    calls, _ = run(arch, out, names, cfg3, st, capsys)
    assert [c[3] for c in calls] == [True, True]
    # reuse switched off (with --forcerun): everything is processed again
    cfg4 = {**cfg2, "batch": {**cfg2["batch"], "reuse_unchanged": False}}
    calls, _ = run(arch, out, names, cfg4, st, capsys)
    assert [c[3] for c in calls] == [False, False]


def test_stamp_covers_entry_files_and_lot_fields_not_the_serial_list(lot):
    _, arch, names = lot
    from accelcal import archive

    meta = archive.load_lot(arch / LOT)
    entry = next(s for s in meta["serials"] if s["serial"] == names[0])
    s0 = stamps.serial_stamp(arch / LOT, meta, entry, "c", "v")
    assert s0 == stamps.serial_stamp(arch / LOT, meta, entry, "c", "v")
    # another serial appended to lot.yaml: this serial's stamp is the same
    more = {**meta, "serials": meta["serials"] + [{"serial": "X-1", "sense_resistor_ohm": 1e3}],
            "_sha256": "0" * 64}
    assert stamps.serial_stamp(arch / LOT, more, entry, "c", "v") == s0
    # its own entry, a lot-level field, the config, the software: all change it
    assert stamps.serial_stamp(arch / LOT, meta, {**entry, "sense_resistor_ohm": 999.0},
                               "c", "v") != s0
    assert stamps.serial_stamp(arch / LOT, {**meta, "operator": "Z"}, entry, "c", "v") != s0
    assert stamps.serial_stamp(arch / LOT, meta, entry, "c2", "v") != s0
    assert stamps.serial_stamp(arch / LOT, meta, entry, "c", "v2") != s0


def test_software_fault_is_not_stamped(lot, tmp_path, monkeypatch, capsys):
    _, arch, names = lot
    from accelcal import serial

    def broken(*a, **k):
        raise ZeroDivisionError("simulated software fault")

    out = tmp_path / LOT
    with monkeypatch.context() as m:
        m.setattr(serial, "measure", broken)
        with pytest.raises(runner.SoftwareFault, match="simulated software fault"):
            run(arch, out, names[:1], load_cfg(), tmp_path / "st.json", capsys)
    assert not (out / names[0] / stamps.STAMP_NAME).exists()
    assert not (tmp_path / "st.json").exists()
    calls, _ = run(arch, out, names[:1], load_cfg(), tmp_path / "st.json", capsys)
    assert calls[0][3] is False and (out / names[0] / "certificate.pdf").exists()


def test_gc_is_paused_per_serial_and_restored_after_a_fault(lot, tmp_path, monkeypatch, capsys):
    """The cyclic GC is off while a serial is processed and on again after it, also on a fault."""
    import gc

    _, arch, names = lot
    from accelcal import serial

    seen = []

    def broken(*a, **k):
        seen.append(gc.isenabled())
        raise ZeroDivisionError("simulated software fault")

    assert gc.isenabled()
    with monkeypatch.context() as m:
        m.setattr(serial, "measure", broken)
        with pytest.raises(runner.SoftwareFault):
            run(arch, tmp_path / LOT, names[:2], load_cfg(), tmp_path / "st.json", capsys)
    assert seen == [False, False]
    assert gc.isenabled()


def test_config_fingerprint_ignores_paths_and_batch_only():
    cfg = load_cfg()
    fp = stamps.config_fingerprint(cfg)
    assert stamps.config_fingerprint({**cfg, "archive": "a", "results": "b",
                                      "batch": {"serials_per_job": 3}}) == fp
    assert stamps.config_fingerprint({**cfg, "random": {**cfg["random"], "tP": 2.7}}) != fp


HTML = ("<html lang='en'><body><h1>Memo test</h1><p>" + "Scale factor K1 and bias k0, "
        "temperature coefficients. " * 30 + "</p><table>" + "".join(
            f"<tr><td>{i}</td><td class='hash'>{i:064x}</td></tr>" for i in range(30))
        + "</table></body></html>")


def test_fastrender_memo_gives_identical_pdf_bytes():
    from accelcal import certificate

    fastrender.uninstall()
    try:
        plain = certificate.html_to_pdf(HTML, date="2026-12-01")
        assert fastrender.install()
        h0 = fastrender.stats()["hits"]
        first = certificate.html_to_pdf(HTML, date="2026-12-01")
        again = certificate.html_to_pdf(HTML, date="2026-12-01")
        assert fastrender.stats()["hits"] > h0          # the second render reused subsets
        assert first == plain and again == plain
        # a different glyph set or date is a different subset: still identical to uncached
        other = HTML.replace("Memo test", "Memo test: Ωµ°")
        cached_other = certificate.html_to_pdf(other, date="2027-01-02")
        fastrender.uninstall()
        assert certificate.html_to_pdf(other, date="2027-01-02") == cached_other
    finally:
        fastrender.install()


def test_dag_chunks_respect_serials_per_job_and_min_jobs(tmp_path):
    """Dry runs of 7 serials: 3 a job -> 3 jobs; 25 a job but min_jobs 2 -> 2; min_jobs 1 -> 1."""
    arch = tmp_path / "archive"
    simulate.write_lot(arch, "LPERF-7", n_serials=7, seed=3, stand={**FAST_STAND, "cycles": 3})

    def n_chunks(batch):
        extra = tmp_path / "batch.yaml"
        extra.write_text(yaml.safe_dump({"batch": batch}))
        out = subprocess.run(
            [str(pathlib.Path(sys.executable).with_name("snakemake")), "-n", "--quiet", "rules",
             "--cores", "1", "--configfile", "config/config.yaml", str(extra),
             "--config", f"archive={arch}", f"results={tmp_path / 'res'}"],
            cwd=ROOT, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        text = out.stdout + out.stderr
        line = next(ln for ln in text.splitlines() if ln.startswith("calibrate_batch"))
        return int(line.split()[1])

    assert n_chunks({"serials_per_job": 3, "min_jobs": 2}) == 3
    assert n_chunks({"serials_per_job": 25, "min_jobs": 2}) == 2
    assert n_chunks({"serials_per_job": 25, "min_jobs": 1}) == 1


def test_atomic_write_gives_ordinary_file_mode(tmp_path):
    import os

    mask = os.umask(0o022)
    os.umask(mask)
    p = tmp_path / "x" / "f.json"
    runner.atomic_write(p, b"{}")
    assert p.read_bytes() == b"{}"
    assert (p.stat().st_mode & 0o777) == (0o666 & ~mask)
    assert [q.name for q in p.parent.iterdir()] == ["f.json"]      # no temporary left
