"""The lot summary's serials table: values rounded as on the certificate, filter choices.

Expected strings are rounded by hand (GUM 7.2.6: U to two significant digits, rounded
half up; the value to the same decimal place), not taken from the code.
"""
from accelcal.issuance import summary_table


def test_value_with_U_is_rounded_to_the_digits_of_U():
    c = summary_table.value_cell("K1", 1.300123456, {"U": 0.000262, "k": 2.0})
    assert c == {"text": "1.30012 ± 0.00026", "sort": "1.300123456", "title": "k = 2"}
    c = summary_table.value_cell("k0", 0.00251234, {"U": 0.0000123, "k": 1.65})
    assert c["text"] == "0.002512 ± 0.000012" and c["title"] == "k = 1.65"
    # U rounded half up with the carry keeping two digits: 0.0996 -> 0.10
    assert summary_table.value_cell("K1", 1.2345, {"U": 0.0996, "k": 2})["text"] == \
        "1.23 ± 0.10"


def test_chi_square_interval_is_printed_never_plus_minus():
    c = summary_table.value_cell("k1", 12.3456, {"U": None, "k": None,
                                                "coverage_interval": [9.87, 17.2]})
    assert c["text"] == "12.3 [9.9 … 17.2]" and "±" not in c["text"] and c["title"] == ""


def test_value_without_U_keeps_seven_digits_and_none_is_empty():
    # a status recorded before key_uncertainty existed (a kept stamp): the value alone
    assert summary_table.value_cell("K1", 1.30012345678, None)["text"] == "1.300123"
    assert summary_table.value_cell("K1", None, {"U": 1e-4}) == {"text": "", "sort": "",
                                                                  "title": ""}


def test_rows_and_filter_choices_count_what_the_lot_holds():
    statuses = [
        {"serial": "A", "status": "accepted", "verdict": "pass", "flags": ["settling"] * 2,
         "key": {"K1": 1.3}, "key_uncertainty": {"K1": {"U": 0.001, "k": 2}}},
        {"serial": "B", "status": "accepted", "verdict": "fail", "flags": [],
         "key": {"K1": 1.6}, "key_uncertainty": {"K1": {"U": 0.001, "k": 2}}},
        {"serial": "C", "status": "rejected", "reasons": []},
        {"serial": "D", "status": "accepted", "verdict": "pass",
         "flags": ["temperature_drift", "settling"], "key": {}, "key_uncertainty": {}},
    ]
    rows = [summary_table.table_row(s, ["K1", "k0"]) for s in statuses]
    assert rows[0]["flags"] == ["settling"]                     # each code once
    assert [r["filter_verdict"] for r in rows] == ["pass", "fail", "rejected", "pass"]
    assert [c["text"] for c in rows[1]["cells"]] == ["1.6000 ± 0.0010", ""]
    assert rows[2]["cells"] == [{"text": "", "sort": "", "title": ""}] * 2
    ch = summary_table.filter_choices(rows)
    assert ch["verdicts"] == [("pass", 2), ("fail", 1), ("rejected", 1)]
    assert ch["flags"] == [("settling", 2), ("temperature_drift", 1), ("(none)", 2)]
