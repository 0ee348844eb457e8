"""Issue 7 machinery: per-serial stamps, WeasyPrint memos, chunking and progress.

The timings themselves are measured by ``make bench`` (scripts/benchmark.py);
these tests check that the speed-ups change nothing but the time.
"""
import json
import pathlib
import re
import subprocess
import sys

import pytest
import yaml
from _shared import snakemake_cmd, suite_config

from accelcal import simulate
from accelcal.run import issue_job, job_files, stamps

ROOT = pathlib.Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}
LOT = "LPERF-1"


def load_cfg():
    cfg = suite_config()
    cfg["register"] = {"enabled": False}
    return cfg


def mtimes(out):
    return {p.parent.name + "/" + p.name: p.stat().st_mtime_ns
            for p in out.glob("*/*") if p.name in ("results.json", "certificate.pdf")}


def run(arch, out, names, cfg, status, capsys):
    calls = []
    issue_job.run_chunk(arch / LOT, out, names, cfg, status,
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
    from accelcal.archive import lot_reader

    meta = lot_reader.load_lot(arch / LOT)
    entry = next(s for s in meta["serials"] if s["serial"] == names[0])
    s0 = stamps.serial_stamp(arch / LOT, meta, entry, "c", "v")
    assert s0 == stamps.serial_stamp(arch / LOT, meta, entry, "c", "v")
    # another serial appended to lot.yaml: this serial's stamp is the same
    more = {**meta, "serials": meta["serials"] + [{"serial": "X-1", "sense_resistor_ohm": 1e3}],
            "_sha256": "0" * 64}
    assert stamps.serial_stamp(arch / LOT, more, entry, "c", "v") == s0
    # ... nor the lot's list of serials with data that a batch job carries (copy check)
    assert stamps.serial_stamp(arch / LOT, {**more, "_data_serials": [names[0], "X-1"]},
                               entry, "c", "v") == s0
    # its own entry, a lot-level field, the config, the software: all change it
    assert stamps.serial_stamp(arch / LOT, meta, {**entry, "sense_resistor_ohm": 999.0},
                               "c", "v") != s0
    assert stamps.serial_stamp(arch / LOT, {**meta, "operator": "Z"}, entry, "c", "v") != s0
    assert stamps.serial_stamp(arch / LOT, meta, entry, "c2", "v") != s0
    assert stamps.serial_stamp(arch / LOT, meta, entry, "c", "v2") != s0


def test_software_fault_is_not_stamped(lot, tmp_path, monkeypatch, capsys):
    _, arch, names = lot
    from accelcal.run import serial

    def broken(*a, **k):
        raise ZeroDivisionError("simulated software fault")

    out = tmp_path / LOT
    with monkeypatch.context() as m:
        m.setattr(serial, "measure", broken)
        with pytest.raises(job_files.SoftwareFault, match="simulated software fault"):
            run(arch, out, names[:1], load_cfg(), tmp_path / "st.json", capsys)
    assert not (out / names[0] / stamps.STAMP_NAME).exists()
    assert not (tmp_path / "st.json").exists()
    calls, _ = run(arch, out, names[:1], load_cfg(), tmp_path / "st.json", capsys)
    assert calls[0][3] is False and (out / names[0] / "certificate.pdf").exists()


def test_gc_is_paused_per_serial_and_restored_after_a_fault(lot, tmp_path, monkeypatch, capsys):
    """The cyclic GC is off while a serial is processed and on again after it, also on a fault."""
    import gc

    _, arch, names = lot
    from accelcal.run import serial

    seen = []

    def broken(*a, **k):
        seen.append(gc.isenabled())
        raise ZeroDivisionError("simulated software fault")

    assert gc.isenabled()
    with monkeypatch.context() as m:
        m.setattr(serial, "measure", broken)
        with pytest.raises(job_files.SoftwareFault):
            run(arch, tmp_path / LOT, names[:2], load_cfg(), tmp_path / "st.json", capsys)
    assert seen == [False, False]
    assert gc.isenabled()


def test_config_fingerprint_ignores_paths_and_batch_only():
    cfg = load_cfg()
    fp = stamps.config_fingerprint(cfg)
    assert stamps.config_fingerprint({**cfg, "archive": "a", "results": "b",
                                      "batch": {"serials_per_job": 3}}) == fp
    assert stamps.config_fingerprint({**cfg, "random": {**cfg["random"], "tP": 2.7}}) != fp


def test_a_batch_patches_no_library(tmp_path):
    """WeasyPrint, pyphen and pydyf are used as released: no run-time patch (issue 16).

    The former ``fastrender`` memos are gone: font subsetting is HarfBuzz's (≈ 2 ms a
    certificate), pyphen is never asked (no ``lang`` on the elements) and the streams are
    deflated once by the render's own finisher.  A renamed library attribute can no longer
    break every serial.
    """
    import pydyf
    import pyphen
    import weasyprint
    from weasyprint.pdf import fonts as wfonts
    from weasyprint.text import line_break

    def state():
        return (wfonts.Font.subset, pydyf.PDF.write, pydyf.Stream.data,
                pyphen.language_fallback, line_break.pyphen.language_fallback,
                weasyprint.HTML.write_pdf, weasyprint.Document.write_pdf)

    before = state()
    simulate.write_lot(tmp_path / "arch", "LP-9", n_serials=1, seed=4, stand=FAST_STAND)
    lot_dir = tmp_path / "arch" / "LP-9"
    meta = yaml.safe_load((lot_dir / "lot.yaml").read_text())
    issue_job.run_chunk(lot_dir, tmp_path / "res" / "LP-9", [s["serial"] for s in meta["serials"]],
                     load_cfg(), tmp_path / "status.json")
    assert list((tmp_path / "res" / "LP-9").glob("*/certificate.pdf"))
    assert state() == before
    for f in state():
        assert not hasattr(f, "__wrapped__") and not hasattr(f, "cache_info"), f


def _streams(pdf):
    """{(page number or object kind, index): decoded bytes} of a PDF's streams (pypdf)."""
    import io

    from pypdf import PdfReader

    r = PdfReader(io.BytesIO(pdf))
    out = {}
    for i, page in enumerate(r.pages):
        out[("page", i)] = page.get_contents().get_data()
    return out


def test_deflate_finisher_keeps_the_content_and_reproducibility():
    """Streams deflated by the render's finisher (level 5, once) decode to what pydyf's own
    level-9 deflate gives: same page content, same text; renders stay byte-identical and
    the repeated streams (font subsets) are taken from the previous render."""
    import io
    import zlib

    import pydyf
    from pypdf import PdfReader

    from accelcal.issuance import cert_pdf, cert_render

    html = ("<html><body><h1>Deflate test</h1><p>" + "Scale factor K1 and bias k0. " * 40
            + "</p><table>" + "".join(f"<tr><td>{i}</td><td>{i:064x}</td></tr>"
                                      for i in range(30)) + "</table></body></html>")
    ours = cert_render.html_to_pdf(html, date="2026-12-01")
    kept = dict(cert_render._DEFLATED)               # this render's streams, for the next
    assert len(kept) >= 3                            # pages, font subsets, sRGB profile
    assert cert_render.html_to_pdf(html, date="2026-12-01") == ours      # reproducible
    assert cert_render._DEFLATED == kept             # the same streams, reused
    # the same document with pydyf deflating (finisher without the deflate step)
    plain_finish = []

    def no_deflate(document, pdf):
        pdf.catalog["Lang"] = pydyf.String(cert_render.PDF_LANG)
        plain_finish.append(True)

    weasy, css, fonts = cert_render._weasy()
    doc = weasy.HTML(string=html, base_url=cert_render.TEMPLATES.as_uri() + "/",
                     url_fetcher=cert_render._fetcher())
    with cert_render._source_date_epoch(cert_render.date_epoch("2026-12-01")):
        theirs = doc.write_pdf(stylesheets=[css], font_config=fonts, finisher=no_deflate,
                               pdf_variant=cert_render.PDF_VARIANT)
    assert plain_finish
    assert ours != theirs
    assert _streams(ours) == _streams(theirs)
    assert cert_pdf.pdf_page_texts(ours) == cert_pdf.pdf_page_texts(theirs)
    assert "Scale factor K1 and bias k0." in cert_pdf.pdf_page_texts(ours)[0]
    # a stream really is deflated at DEFLATE_LEVEL: the raw page stream re-deflated matches
    content = PdfReader(io.BytesIO(ours)).pages[0]["/Contents"].get_object()
    raw = content.get_data()
    assert content._data == zlib.compress(raw, cert_render.DEFLATE_LEVEL)
    assert content["/Filter"] == "/FlateDecode"


def lot_names(lot_dir):
    return [e["serial"] for e in yaml.safe_load((lot_dir / "lot.yaml").read_text())["serials"]]


def test_dag_chunks_respect_serials_per_job_and_min_jobs(tmp_path):
    """Dry runs of 7 serials: 3 a job -> 3 jobs; 25 a job but min_jobs 2 -> 2; min_jobs 1 -> 1."""
    arch = tmp_path / "archive"
    simulate.write_lot(arch, "LPERF-7", n_serials=7, seed=3, stand={**FAST_STAND, "cycles": 3})

    def n_chunks(batch):
        extra = tmp_path / "batch.yaml"
        extra.write_text(yaml.safe_dump({"batch": batch}))
        out = subprocess.run(
            snakemake_cmd(arch, tmp_path / "res", "-n", cores=1, configfiles=[extra]),
            cwd=ROOT, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        text = out.stdout + out.stderr
        line = next(ln for ln in text.splitlines() if ln.startswith("calibrate_batch"))
        return int(line.split()[1])

    # the workflow's DAG once (a dry run is a Snakemake start); the plan it is built from
    # in-process for all three settings
    assert n_chunks({"serials_per_job": 3, "min_jobs": 2}) == 3
    from accelcal.run import batches

    cfg = suite_config()
    for batch, n in (({"serials_per_job": 3, "min_jobs": 2}, 3),
                     ({"serials_per_job": 25, "min_jobs": 2}, 2),
                     ({"serials_per_job": 25, "min_jobs": 1}, 1)):
        plan = batches.plan(arch, tmp_path / "res", {**cfg, "batch": batch})
        assert len(plan["batches"]) == n, batch
        assert sorted(e["serial"] for b in plan["batches"] for _, e in b) == \
            sorted(lot_names(arch / "LPERF-7"))


def test_atomic_write_gives_ordinary_file_mode(tmp_path):
    import os

    mask = os.umask(0o022)
    os.umask(mask)
    p = tmp_path / "x" / "f.json"
    job_files.atomic_write(p, b"{}")
    assert p.read_bytes() == b"{}"
    assert (p.stat().st_mode & 0o777) == (0o666 & ~mask)
    assert [q.name for q in p.parent.iterdir()] == ["f.json"]      # no temporary left


def test_benchmark_reads_the_batch_jobs_own_logs(lot, tmp_path, capsys):
    """benchmark.batch_accounting parses the line run_batch writes (not a copy of it)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import benchmark
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    _, arch, names = lot
    logs = tmp_path / "results" / ".accelcal" / "logs"
    logs.mkdir(parents=True)
    out, cfg = tmp_path / LOT, load_cfg()
    _, err1 = run(arch, out, names[:1], cfg, tmp_path / "a.json", capsys)     # 1 processed
    _, err2 = run(arch, out, names[:1], cfg, tmp_path / "a.json", capsys)     # 1 unchanged
    (logs / "batch0.log").write_text(err1)
    (logs / "batch1.log").write_text(err2)
    (logs / "issue.log").write_text(err1)           # not a batch job's log: not counted
    acc = benchmark.batch_accounting(tmp_path / "results")
    assert acc["jobs"] == 2 and acc["processed"] == 1
    cpu = [float(x) for x in re.findall(r"\(([\d.]+) s CPU\)", err1 + err2)]
    assert len(cpu) == 2 and acc["batch_cpu_s"] == pytest.approx(sum(cpu))
    assert acc["batch_cpu_s"] > 0                   # processing a serial takes CPU time
    assert benchmark.batch_accounting(tmp_path / "nothing") == \
        {"jobs": 0, "processed": 0, "batch_cpu_s": 0.0}
