"""End-to-end: Snakemake on a simulated archive (conftest.shared_run); output contract."""
import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from _contracts import spec_schema, spec_schema_with_additions  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).parent / "snakemake")


@pytest.fixture(scope="module")
def done(shared_run):
    """The session's shared run (conftest.py): lots LA-1 and LB-2 are this module's."""
    return shared_run["base"], shared_run["truths"]


def test_every_lot_and_serial_has_its_outputs(done):
    base, truths = done
    res_schema = spec_schema("results.schema.json")
    rej_schema = spec_schema("rejected.schema.json")
    for lot, tr in truths.items():
        d = base / "results" / lot
        rej = json.loads((d / "rejected.json").read_text())
        jsonschema.validate(rej, rej_schema)
        assert rej == []
        rows = list(csv.DictReader(open(d / "lot-summary.csv")))
        assert [r["serial"] for r in rows] == list(tr)
        html = (d / "lot-summary.html").read_text()
        assert re.findall(r'<td class="serial">([^<]*)</td>', html) == list(tr)
        for s in tr:
            r = json.loads((d / s / "results.json").read_text())
            # an OA-only lot leaves deltaP "not assessed": the documented addition to v1
            na = any(c["verdict"] == "not assessed" for c in r["conformity"])
            jsonschema.Draft202012Validator(
                spec_schema_with_additions("results.schema.json") if na else res_schema
            ).validate(r)
            assert r["serial"] == s and r["lot"] == lot
            # the production configuration: the adaptive Monte Carlo (JCGM 101 7.9), batches
            # of 10^4 until stable, ran end to end (the other runs of the suite: one batch)
            mc = r["uncertainty_budget"]["monte_carlo"]
            assert mc["adaptive"] and mc["batches"] >= 2 and mc["batch_draws"] == 10000
            assert mc["draws"] == mc["batches"] * mc["batch_draws"]
            pdf = (d / s / "certificate.pdf").read_bytes()
            assert pdf.startswith(b"%PDF") and pdf.rstrip().endswith(b"%%EOF")
            files = {i["file"] for i in r["provenance"]["inputs"]}
            assert f"{s}/tumble/OA/T+20/cycle1.csv" in files and "lot.yaml" in files


def test_results_close_to_truth_end_to_end(done):
    base, truths = done
    for lot, tr in truths.items():
        for s, t in tr.items():
            c = json.loads((base / "results" / lot / s / "results.json").read_text())
            c = c["coefficients"]
            assert abs(c["K1"]["value"] / t["K1_mA_per_g"] - 1) < 25e-6
            assert abs(c["k0"]["value"] - t["k0_g"]) < 15e-6


def test_lot_without_pa_reports_not_tested(done):
    base, truths = done
    s = next(iter(truths["LB-2"]))
    c = json.loads((base / "results" / "LB-2" / s / "results.json").read_text())["coefficients"]
    assert c["MP"]["value"] is None and "not tested" in c["MP"]["reason"]
    assert c["hT"]["value"] is None and "ramp" in c["hT"]["reason"]


def test_noop_rerun_does_nothing(shared_dry_run):
    p = shared_dry_run
    assert p.returncode == 0
    assert "Nothing to be done" in p.stdout + p.stderr


def test_lint_clean():
    p = subprocess.run([SNAKEMAKE, "--lint"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Lints for" not in p.stdout + p.stderr
