"""Issue 23 through the product: a lot in the documented new form (head_angle_arcsec
without acceleration_setting_g, the voltmeter's two terms, the stated calibrations but
one) runs through Snakemake into PDFs; the missing one is assumed, printed and flagged;
the voltmeter's polarity and non-linearity and the resistor's temperature coefficient
are in the budget of results.json.
"""
import json
import re
import subprocess
from pathlib import Path

import jsonschema
import pytest
from _contracts import spec_schema_with_additions
from _shared import snakemake_cmd

from accelcal import simulate
from accelcal.issuance import cert_pdf

ROOT = Path(__file__).resolve().parents[1]
NEW_FORM = {"head_angle_arcsec": 2.0, "voltmeter_pct_of_reading": 0.0035,
            "voltmeter_pct_of_range": 0.0005, "voltmeter_range_V": 10, "temperature_C": 0.1,
            "level_arcsec": 2, "item_temperature_C": 0.3, "sense_resistor_ohm": 0.02,
            "sense_resistor_tempco_ppm_per_C": 3, "sense_resistor_in_chamber": True,
            "voltmeter_linearity_pct_of_range": 0.0002}     # no fixture_alignment_rad
LOT = "LNEW-1"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("newform")
    arch, res = base / "archive", base / "results"
    simulate.write_lot(arch, LOT, n_serials=2, seed=2323,
                       stand={"launches_s": [300, 300, 900], "ramp": True,
                              "lot_uncertainty": NEW_FORM})
    text = (arch / LOT / "lot.yaml").read_text()
    assert "head_angle_arcsec" in text and "acceleration_setting_g" not in text
    p = subprocess.run(snakemake_cmd(arch, res), cwd=ROOT, capture_output=True,
                       text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-4000:]
    return {"res": res / LOT}


@pytest.mark.slow
def test_new_form_lot_is_certified_with_the_assumed_limit_shown(run):
    pdfs = sorted(run["res"].glob("*/certificate.pdf"))
    assert len(pdfs) == 2
    assert not json.loads((run["res"] / "rejected.json").read_text())
    schema = spec_schema_with_additions("results.schema.json")
    for pdf in pdfs:
        res = json.loads((pdf.parent / "results.json").read_text())
        jsonschema.validate(res, schema)
        (flag,) = [f for f in res["quality_flags"] if f["code"] == "stand_limit_assumed"]
        assert "stand.uncertainty.fixture_alignment_rad" in flag["message"]
        budget = res["uncertainty_budget"]["coefficients"]
        keys = {b["key"] for b in budget["k0"]["sources"]}
        assert {"head_angle", "volt_polarity", "volt_linearity", "fixture"} <= keys
        assert "head" not in keys                       # no acceleration setting stated
        assert "resistor_tempco" in {b["key"] for b in budget["betaT1"]["sources"]}
        text = re.sub(r"\s+", " ", " ".join(cert_pdf.pdf_page_texts(pdf.read_bytes())))
        assert "Limits assumed" in text and "fixture_alignment_rad" in text.replace(" ", "")
        assert "angle setting 2 arcsec per graduation" in text
