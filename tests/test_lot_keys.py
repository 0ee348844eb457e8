"""Issue 23, item 2: a key of lot.yaml that the format does not define is refused by name,
with its line and the nearest valid name (a misspelt limit never drops out of the budget).

The lines are found in the text the test wrote, never taken from the pipeline.
"""
import pytest

from accelcal import simulate
from accelcal.archive import lot_reader, yaml_reader

R = 1000.02


def lot_text(**kw):
    stand = {**simulate.DEFAULT_STAND, **kw}
    return simulate.lot_yaml_text("LK-1", [("AL15-00001", R), ("AL15-00002", R)], stand)


def write(tmp_path, text):
    d = tmp_path / "LK-1"
    d.mkdir()
    (d / "lot.yaml").write_text(text)
    return d


def line_of(text, needle):
    (n,) = [i + 1 for i, s in enumerate(text.splitlines()) if needle in s]
    return n


def refused(tmp_path, text):
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(write(tmp_path, text))
    return e.value.reasons


@pytest.mark.parametrize("after, typo, meant, place", [
    # stand.uncertainty: the case, beside the real key
    ("    voltmeter_range_V: 10\n", "    voltmeter_pct_of_rnage: 0.0005\n",
     "voltmeter_pct_of_range", "stand/uncertainty"),
    ("    level_arcsec: 2\n", "    head_angle_arcsecs: 2\n", "head_angle_arcsec",
     "stand/uncertainty"),
    ("    item_temperature_C: 0.3\n", "    sense_resistor_tempco_ppm_per_K: 3\n",
     "sense_resistor_tempco_ppm_per_C", "stand/uncertainty"),
    # stand
    ("  g_local_m_s2: 9.8106\n", "  g_local_uncertainty_m_s: 2.0e-6\n",
     "g_local_uncertainty_m_s2", "stand"),
    ("  g_local_m_s2: 9.8106\n", "  calibration_certificate:\n    - {role: voltmeter, id: X}\n",
     "calibration_certificates", "stand"),
    # top level
    ("operator: I. Petrenko\n", "costumer: Navigation Ltd\n", "customer", "the top level"),
])
def test_unknown_key_is_refused_with_its_line_and_the_nearest_name(
        tmp_path, after, typo, meant, place):
    text = lot_text()
    assert after in text
    text = text.replace(after, after + typo, 1)
    reasons = refused(tmp_path, text)
    key = typo.strip().split(":")[0]
    (r,) = [r for r in reasons if repr(key) in r["message"]]
    assert r["file"] == "lot.yaml"
    assert r["line"] == line_of(text, key + ":")
    assert f"did you mean {meant}?" in r["message"]
    assert (f"under {place}" if place != "the top level" else "at the top level") \
        in r["message"]


def test_each_unknown_key_gets_its_own_reason(tmp_path):
    text = lot_text().replace("    temperature_C: 0.1\n",
                              "    temperature_C: 0.1\n    temprature_C: 0.1\n"
                              "    zz_unrelated_field: 1\n", 1)
    reasons = refused(tmp_path, text)
    msgs = {r["line"]: r["message"] for r in reasons}
    assert "did you mean temperature_C?" in msgs[line_of(text, "temprature_C")]
    # nothing near: the valid names are listed instead of a guess
    far = msgs[line_of(text, "zz_unrelated_field")]
    assert "did you mean" not in far and "voltmeter_pct_of_range" in far


def test_unknown_key_in_a_serial_entry_rejects_that_serial(tmp_path):
    text = lot_text().replace("{serial: AL15-00002, sense_resistor_ohm: 1000.02}",
                              "{serial: AL15-00002, sense_resistor_ohm: 1000.02, "
                              "sense_resistor_ohms: 1000.03}")
    d = write(tmp_path, text)
    meta, error, bad, _ = lot_reader.read_lot(d)
    assert error is None
    (r,) = [r for r in bad["AL15-00002"] if "sense_resistor_ohms" in r["message"]]
    assert r["line"] == line_of(text, "sense_resistor_ohms")
    assert "did you mean sense_resistor_ohm?" in r["message"]
    assert not any("sense_resistor_ohms" in r["message"] for r in bad.get("AL15-00001", []))


def test_every_key_the_format_defines_is_accepted(tmp_path):
    """Control: the documented example of archive-format.md (both head forms, the
    two-term voltmeter, every optional and stated field) loads."""
    text = lot_text(lot_uncertainty={
        "acceleration_setting_g": 2.0e-5, "head_angle_arcsec": 2.0,
        "voltmeter_pct_of_reading": 0.0035, "voltmeter_pct_of_range": 0.0005,
        "voltmeter_range_V": 10, "temperature_C": 0.1, "item_temperature_C": 0.3,
        "fixture_alignment_rad": 1.0e-4, "level_arcsec": 2, "sense_resistor_ohm": 0.02,
        "sense_resistor_tempco_ppm_per_C": 3, "sense_resistor_in_chamber": False,
        "voltmeter_linearity_pct_of_range": 0.0002, "resolution_V": 1.0e-7,
        "distribution": "rectangular"})
    text = text.replace("operator:", "customer: Navigation Ltd\noperator:")
    meta = lot_reader.load_lot(write(tmp_path, text))
    su = meta["stand"]["uncertainty"]
    assert su["sense_resistor_in_chamber"] is False and su["head_angle_arcsec"] == 2.0
    assert meta["stand"]["calibration_certificates"][2]["role"] == "voltmeter"
