"""Issue 23 item 1: every scenario of the validation study, two serials each, through
Snakemake into signed PDF certificates (the study itself runs the science in-process and
never renders: a lot.yaml form it uses but the template cannot print would pass it).

One archive holds one lot per scenario (the study's own draws, `quick` launches); one
Snakemake run (what `make batch` runs) processes them.  Every serial ends either as a
certificate (PDF, results.json valid against the contract, the PDF's text naming the
serial) or, only in the scenarios built to be rejected, in rejected.json with a reason.
"""
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from _contracts import spec_schema_with_additions
from _scripts import load_script
from _shared import snakemake_cmd

ROOT = Path(__file__).resolve().parents[1]
RUN_SNAKEMAKE = [sys.executable, str(ROOT / "scripts" / "run_snakemake.py")]
study = load_script("validation_study")

#: scenarios whose serials may be rejected (the drift beyond U they were built for)
MAY_REJECT = {"drift_reject"}


def _lot(scenario):
    return "LV-" + scenario.replace("_", "-")


@pytest.fixture(scope="module")
def scenario_run(tmp_path_factory):
    from accelcal import simulate

    base = tmp_path_factory.mktemp("scenarios")
    arch, res = base / "archive", base / "results"
    serials = {}
    for j, scenario in enumerate(sorted(study.SCENARIOS)):
        truth, stand = study.draw_case(scenario, 5100 + j, quick=True)
        tr = simulate.write_lot(arch, _lot(scenario), n_serials=2, seed=5100 + j,
                                truth=truth, stand=stand,
                                serial_prefix=f"V{j:02d}-")
        serials[scenario] = list(tr)
    # the tests' configuration (one Monte Carlo batch a serial): what is judged here is that
    # every scenario's lot.yaml and data render, not the adaptive procedure
    p = subprocess.run(snakemake_cmd(arch, res, snakemake=RUN_SNAKEMAKE),
                       cwd=ROOT, capture_output=True, text=True, timeout=1500)
    assert p.returncode == 0, p.stderr[-3000:]
    return res, serials


@pytest.mark.slow
def test_every_scenario_renders_its_certificates(scenario_run):
    from pypdf import PdfReader

    res, serials = scenario_run
    schema = spec_schema_with_additions("results.schema.json")
    issued = 0
    for scenario, names in serials.items():
        d = res / _lot(scenario)
        rejected = {r["serial"]: r for r in json.loads((d / "rejected.json").read_text())}
        for s in names:
            if s in rejected:
                assert scenario in MAY_REJECT, (scenario, rejected[s])
                assert rejected[s]["reasons"], rejected[s]
                assert not (d / s / "certificate.pdf").exists()
                continue
            r = json.loads((d / s / "results.json").read_text())
            jsonschema.Draft202012Validator(schema).validate(r)
            pdf = d / s / "certificate.pdf"
            text = " ".join(page.extract_text() for page in PdfReader(pdf).pages)
            assert s in text and "For the navigation system" in text, (scenario, s)
            assert (d / s / "certificate.dcc.xml").exists()
            issued += 1
    # every scenario but the one built to be rejected certifies both of its serials
    assert issued >= 2 * (len(serials) - len(MAY_REJECT))


@pytest.mark.slow
def test_scenario_statements_reach_the_certificate(scenario_run):
    """What a scenario is about is printed: assumed limits flagged, the runs' branches."""
    from pypdf import PdfReader

    res, serials = scenario_run
    s = serials["stated_missing"][0]
    r = json.loads((res / _lot("stated_missing") / s / "results.json").read_text())
    assert "stand_limit_assumed" in {f["code"] for f in r["quality_flags"]}
    text = " ".join(p.extract_text() for p in
                    PdfReader(res / _lot("stated_missing") / s / "certificate.pdf").pages)
    assert "assumed" in text
    s = serials["history_known"][0]
    r = json.loads((res / _lot("history_known") / s / "results.json").read_text())
    th = r.get("thermal_history") or {}
    assert th.get("order_known") is True and th.get("corrected") is True, th
    assert {row.get("branch") for row in th["runs"] if row["kind"] == "tumble"} >= {
        "heating", "cooling"}, th["runs"]
    text = " ".join(p.extract_text() for p in
                    PdfReader(res / _lot("history_known") / s / "certificate.pdf").pages)
    assert "branch" in text
