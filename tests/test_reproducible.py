"""Byte-reproducible outputs: two Snakemake runs into two results folders give identical files."""
import json
import os
import subprocess
from pathlib import Path

import pytest
from _shared import snakemake_cmd

from accelcal import simulate
from accelcal.issuance import cert_pdf, cert_render
from accelcal.run import fingerprint

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}
LOT = "LREP-1"


def run_snakemake(archive, results, env=None):
    p = subprocess.run(snakemake_cmd(archive, results, production=True),
                       cwd=ROOT, capture_output=True, text=True, timeout=900,
                       env={**os.environ, **(env or {})})
    assert p.returncode == 0, p.stderr[-3000:]


def software(results):
    """The (software_version, templates_sha256) pairs of the lot's results.json."""
    out = set()
    for p in Path(results).glob(f"{LOT}/*/results.json"):
        prov = json.loads(p.read_text())["provenance"]
        out.add((prov["software_version"], prov["templates_sha256"]))
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("repro")
    arch = base / "archive"
    truths = simulate.write_lot(arch, LOT, n_serials=2, seed=31, stand=FAST_STAND)
    a, b = base / "results-first", base / "the-other-results-folder"
    code_before = fingerprint.code_sha256()
    run_snakemake(arch, a)
    # a different SOURCE_DATE_EPOCH in the environment must not matter either
    run_snakemake(arch, b, env={"SOURCE_DATE_EPOCH": "1234567890"})
    # the property is about the same software: a checkout edited during the test cannot
    # check it, and that is a failure (never a skip: a skipped check reads as a pass)
    if fingerprint.code_sha256() != code_before or len(software(a) | software(b)) != 1:
        pytest.fail("the checkout changed between the two runs (code, templates or VERSION): "
                    "reproducibility could not be checked; rerun on a quiet checkout")
    assert len(list(a.glob(f"{LOT}/*/results.json"))) == len(truths) == 2
    return base, a, b, list(truths)


@pytest.mark.slow
def test_results_and_certificates_are_byte_identical(runs):
    base, a, b, serials = runs
    for s in serials:
        for f in ("results.json", "certificate.pdf", "certificate.dcc.xml"):
            x, y = (a / LOT / s / f).read_bytes(), (b / LOT / s / f).read_bytes()
            assert x == y, f"{s}/{f} differs between the two runs"
    for f in ("lot-summary.csv", "lot-summary.html", "rejected.json"):
        assert (a / LOT / f).read_bytes() == (b / LOT / f).read_bytes(), f


@pytest.mark.slow
def test_no_absolute_paths_or_clock_inside(runs):
    base, a, b, serials = runs
    for s in serials:
        res = (a / LOT / s / "results.json").read_text()
        pdf = (a / LOT / s / "certificate.pdf").read_bytes()
        inside = [res, " ".join(cert_pdf.pdf_page_texts(pdf)), cert_pdf.pdf_xmp(pdf)]
        inside += [d.decode() for d, _ in cert_pdf.pdf_attachments(pdf).values()]
        for text in inside:
            assert str(base) not in text and "/tmp" not in text
        for f in json.loads(res)["provenance"]["inputs"]:
            assert not f["file"].startswith("/") and ".." not in f["file"]
        assert str(base).encode() not in pdf


@pytest.mark.slow
def test_provenance_names_every_input_with_its_sha256(runs):
    import hashlib
    base, a, b, serials = runs
    for s in serials:
        prov = json.loads((a / LOT / s / "results.json").read_text())["provenance"]
        listed = {f["file"]: f["sha256"] for f in prov["inputs"]}
        on_disk = {p.relative_to(base / "archive" / LOT).as_posix(): p
                   for p in (base / "archive" / LOT / s).rglob("*.csv")}
        on_disk["lot.yaml"] = base / "archive" / LOT / "lot.yaml"
        assert set(listed) == set(on_disk)
        for f, p in on_disk.items():
            assert listed[f] == hashlib.sha256(p.read_bytes()).hexdigest(), f
        assert prov["software_version"] and len(prov["config_sha256"]) == 64
        assert len(prov["templates_sha256"]) == 64


def test_same_process_renders_twice_identically():
    """Font subsets and PDF ids do not depend on what was rendered before in the process."""
    html = "<html><body><h1>x</h1><p>µ ° ± Ω ≤ αβγ</p></body></html>"
    att = [{"name": "results.json", "data": b"{}", "relationship": "Data"}]
    one = cert_render.html_to_pdf(html, attachments=att, date="2026-12-01")
    cert_render.html_to_pdf("<html><body><p>other text Ж</p></body></html>")
    two = cert_render.html_to_pdf(html, attachments=att, date="2026-12-01")
    assert one == two
    assert cert_render.html_to_pdf(html, attachments=att, date="2026-12-02") != one
