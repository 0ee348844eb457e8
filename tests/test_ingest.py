"""Ingest of the stand's CSV files: parsing, line numbers, exclusions, spikes, settling.

Each test builds a file (hand-made or from the simulator), changes known lines
and checks what ingest reports against what the test itself knows about the
file (expected means are computed here with the csv module, not by ingest).
"""
import csv
import io

import numpy as np
import pytest

from accelcal import simulate
from accelcal.ingest import csv_tables, folder_rules, stand_files
from accelcal.ingest.csv_tables import InputError

CFG = {"min_readings": 5, "spike_k_mad": 6.0, "resolution_V": 1e-7,
       "settle_threshold_V": 5e-5, "settle_action": "flag"}
RANGE_V = 10.0
N = 20  # readings per position in these files
STAND = {**simulate.DEFAULT_STAND, "readings_per_position": N}


def cycle_text(seed=1, comments=("stand simulator", "cycle 1")):
    rng = np.random.default_rng(seed)
    return simulate.tumble_cycle_csv(simulate.DEFAULT_TRUTH, STAND, "OA", 20.1, rng, 1000.0,
                                     header_comment=list(comments))


def data_lines(text):
    """(1-based line number, row fields) of every data row, found independently of ingest."""
    lines = text.split("\n")
    hdr = next(i for i, s in enumerate(lines) if not s.startswith("#"))
    return [(i + 1, lines[i].split(",")) for i in range(hdr + 1, len(lines)) if lines[i]]


def block_rows(text, stroke, pos):
    return [(ln, f) for ln, f in data_lines(text) if f[2] == stroke and int(f[1]) == pos]


def set_field(text, line, col, value):
    lines = text.split("\n")
    f = lines[line - 1].split(",")
    f[col] = value
    lines[line - 1] = ",".join(f)
    return "\n".join(lines)


def expected_means(text):
    """Per (stroke, position) mean voltage, with the csv module."""
    body = "\n".join(s for s in text.split("\n") if not s.startswith("#"))
    acc = {}
    for row in csv.DictReader(io.StringIO(body)):
        acc.setdefault((row["stroke"], int(row["position"])), []).append(float(row["voltage_V"]))
    return {k: np.mean(v) for k, v in acc.items()}


def parse(text, cfg=CFG, rel="S/tumble/OA/T+20/cycle1.csv"):
    return stand_files.parse_cycle(text.encode(), rel, cfg, RANGE_V)


def reasons_of(text, cfg=CFG):
    with pytest.raises(InputError) as e:
        parse(text, cfg)
    return e.value.reasons


# --- a good file -------------------------------------------------------------------------

def test_good_file_means_counts_and_temperatures():
    text = cycle_text()
    cd = parse(text)
    exp = expected_means(text)
    for st in ("FS", "BS"):
        bs = cd.strokes[st]
        np.testing.assert_allclose(bs.mean_V, [exp[(st, j)] for j in range(1, 10)], rtol=0,
                                   atol=1e-12)
        assert list(bs.n_used) == [N] * 9
        assert (bs.n_overload, bs.n_out_of_range, bs.n_spikes, bs.n_trimmed) == (0, 0, 0, 0)
        assert bs.unsettled == []
    temps = [float(f[4]) for _, f in data_lines(text)]
    assert cd.temp_mean_C == pytest.approx(np.mean(temps), abs=1e-12)
    assert (cd.temp_min_C, cd.temp_max_C) == (min(temps), max(temps))


def test_line_numbers_count_comment_and_header_lines():
    text = cycle_text(comments=("a", "b", "c"))
    tab = csv_tables.read_table(text.encode(), "f.csv", csv_tables.CYCLE_COLUMNS, ("stroke",))
    assert tab.n_comment_lines == 3
    assert list(tab.line[:2]) == [5, 6]  # 3 comments + header, then 1-based
    assert tab.line[-1] == len(text.split("\n")) - 1


def test_crlf_and_bom_are_accepted_with_identical_means():
    text = cycle_text()
    a = parse(text)
    b = parse("\ufeff" + text.replace("\n", "\r\n"))
    for st in ("FS", "BS"):
        np.testing.assert_array_equal(a.strokes[st].mean_V, b.strokes[st].mean_V)


def test_no_false_spikes_on_clean_data():
    """The robust rule must not eat honest readings (k = 6 robust sigmas, pooled scale)."""
    total = 0
    for seed in range(30):
        cd = parse(cycle_text(seed=seed))
        total += sum(cd.strokes[s].n_spikes for s in ("FS", "BS"))
    assert total == 0


# --- CSV-level faults: each reason names the line ------------------------------------------

def test_wrong_header_names_line_and_columns():
    text = cycle_text(comments=("x",)).replace("voltage_V", "voltage")
    (r,) = reasons_of(text)
    assert r["line"] == 2 and "voltage_V" in r["message"] and "voltage" in r["message"]


def test_wrong_field_count_in_one_row():
    text = cycle_text()
    ln, _ = data_lines(text)[40]
    text = set_field(text, ln, 4, "20.1,7")
    (r,) = reasons_of(text)
    assert r["line"] == ln and "6 fields, expected 5" in r["message"]


@pytest.mark.parametrize("bad", ["abc", "nan", "NaN", "inf", "", "1.2.3"])
def test_non_numeric_or_nan_value(bad):
    text = cycle_text()
    ln, _ = data_lines(text)[57]
    (r,) = reasons_of(set_field(text, ln, 3, bad))
    assert r["line"] == ln and "voltage_V" in r["message"] and "not a finite number" in r["message"]


def test_every_bad_value_is_listed_not_only_the_first():
    text = cycle_text()
    lines = [data_lines(text)[i][0] for i in (5, 90, 200)]
    for ln in lines:
        text = set_field(text, ln, 4, "warm")
    assert [r["line"] for r in reasons_of(text)] == lines


def test_many_bad_values_are_capped_with_a_count():
    text = cycle_text()
    for ln, _ in data_lines(text)[:30]:
        text = set_field(text, ln, 4, "x")
    rs = reasons_of(text)
    assert len(rs) == csv_tables.MAX_REASONS_PER_FILE + 1
    assert "20 more" in rs[-1]["message"]


def test_duplicated_row():
    text = cycle_text()
    lines = text.split("\n")
    ln, _ = data_lines(text)[33]
    lines.insert(ln, lines[ln - 1])  # the copy becomes line ln + 1
    (r,) = reasons_of("\n".join(lines))
    assert r["line"] == ln + 1 and "duplicated row" in r["message"]


def test_rows_out_of_order():
    text = cycle_text()
    lines = text.split("\n")
    ln, _ = data_lines(text)[70]
    lines[ln - 1], lines[ln] = lines[ln], lines[ln - 1]
    rs = reasons_of("\n".join(lines))
    assert rs[0]["line"] == ln + 1 and "time goes backwards" in rs[0]["message"]


def test_time_going_backwards():
    text = cycle_text()
    ln, f = data_lines(text)[100]
    text = set_field(text, ln, 0, "3.0")
    (r,) = reasons_of(text)
    assert r["line"] == ln and "time goes backwards" in r["message"] and "3" in r["message"]


def test_comment_inside_data_and_empty_line():
    text = cycle_text()
    lines = text.split("\n")
    ln, _ = data_lines(text)[10]
    lines.insert(ln - 1, "# operator note")
    lines.insert(ln + 20, "")
    rs = reasons_of("\n".join(lines))
    assert rs[0]["line"] == ln and "comment line inside the data" in rs[0]["message"]
    assert rs[1]["line"] == ln + 21 and "empty line" in rs[1]["message"]


def test_empty_and_header_only_files():
    (r,) = reasons_of("")
    assert "missing header" in r["message"]
    (r,) = reasons_of("time_s,position,stroke,voltage_V,temp_C\n")
    assert r["line"] == 2 and "no data rows" in r["message"]


def test_binary_and_non_utf8_files():
    with pytest.raises(InputError) as e:
        stand_files.parse_cycle(b"\xff\xfe\x00t", "f.csv", CFG, RANGE_V)
    assert "UTF-8" in e.value.reasons[0]["message"]


# --- messages that name the right thing (issue 13) ------------------------------------------

def test_latin1_byte_names_its_line_and_the_byte():
    text = cycle_text()
    ln = data_lines(text)[30][0]
    raw = text.encode().split(b"\n")
    raw[ln - 1] += b" \xb0C"
    with pytest.raises(InputError) as e:
        stand_files.parse_cycle(b"\n".join(raw), "f.csv", CFG, RANGE_V)
    (r,) = e.value.reasons
    assert r["line"] == ln
    assert r["message"].startswith(f"line {ln} is not UTF-8 text: byte 0xB0 (invalid start "
                                   "byte; in Latin-1 it would be '°')")


def test_cr_only_line_ends_are_named_as_such():
    (r,) = reasons_of(cycle_text().replace("\n", "\r"))
    assert r["line"] == 1 and "lines end with CR only (old Mac format)" in r["message"]
    text = cycle_text()
    ln = data_lines(text)[5][0]
    lines = text.split("\n")
    lines[ln - 1] = lines[ln - 1].replace(",", ",\r", 1)     # a stray CR inside one line
    (r,) = reasons_of("\n".join(lines))
    assert r["line"] == ln and "carriage return (CR) without a line feed" in r["message"]


def test_trailing_comma_in_the_header():
    text = cycle_text()
    lines = text.split("\n")
    h = next(i for i, x in enumerate(lines) if not x.startswith("#"))
    lines[h] += ","
    (r,) = reasons_of("\n".join(lines))
    assert r["line"] == h + 1
    assert r["message"] == ("header 'time_s,position,stroke,voltage_V,temp_C,' ends with a comma "
                            "(an empty column name after temp_C); expected "
                            "'time_s,position,stroke,voltage_V,temp_C'")
    lines[h] = "time_s,,position,stroke,voltage_V,temp_C"
    (r,) = reasons_of("\n".join(lines))
    assert "an empty column name (a stray comma?)" in r["message"]


@pytest.mark.parametrize("extra", ["\n", "\n\n\n", "  \n"])
def test_empty_lines_at_the_end_are_one_reason_naming_the_first(extra):
    text = cycle_text()
    n_lines = len(text.split("\n")) - 1             # text ends with its final line end
    rs = reasons_of(text + extra)
    k = extra.count("\n")
    assert rs == [{"file": "S/tumble/OA/T+20/cycle1.csv", "line": n_lines + 1, "message":
                   f"{k} empty line{'s' if k > 1 else ''} at the end of the file (from line "
                   f"{n_lines + 1}): the stand writes none; was the file edited?"}]


def test_unsafe_text_from_the_file_is_escaped_in_messages():
    text = cycle_text()
    ln = data_lines(text)[3][0]
    (r,) = reasons_of(set_field(text, ln, 2, "F\u202eS\x07"))
    assert r["message"] == "stroke 'F\\u202eS\\x07' is not FS or BS"


@pytest.mark.parametrize("name, kind, expect", [
    ("T+020", "folder", "it has leading zeros; not guessed (rename it T+20 if +20 degC"),
    ("T20", "folder", "it has no sign"),
    ("T+\uff12\uff10", "folder", "its digits are not ASCII digits"),
    ("T-0", "folder", "not the canonical form"),
    ("T+20", "symbolic link", "'T+20' is a symbolic link; links are not followed"),
    ("T+20", "regular file", "'T+20' is a regular file, not a setpoint folder"),
    ("warm", "folder", "'warm' is not a setpoint folder like T+20 or T-40"),
])
def test_setpoint_folder_names_are_refused_not_guessed(name, kind, expect):
    assert stand_files.SETPOINT_DIR.match(name) is None or kind != "folder"
    assert expect in folder_rules.setpoint_dir_problem(name, kind)


@pytest.mark.parametrize("name, ok", [("T+20", 20), ("T-40", -40), ("T+0", 0), ("T+125", 125)])
def test_canonical_setpoint_folders(name, ok):
    assert int(stand_files.SETPOINT_DIR.match(name).group(1)) == ok


# --- cut-short files -----------------------------------------------------------------------

def test_cut_inside_a_number_last_row_parses_but_blocks_are_missing():
    text = cycle_text()
    ln, f = block_rows(text, "BS", 4)[7]
    lines = text.split("\n")[:ln]
    lines[-1] = lines[-1][:-2]  # temp_C "20.093" -> "20.0": still 5 fields, still a number
    cut = "\n".join(lines)
    assert len(lines[-1].split(",")) == 5
    rs = reasons_of(cut)
    msgs = " | ".join(r["message"] for r in rs)
    assert rs[0]["line"] == ln and "no line end" in rs[0]["message"]
    assert rs[1]["line"] == ln and "BS position 3, BS position 2, BS position 1 missing" in msgs


def test_cut_inside_a_field_gives_the_contract_message():
    text = cycle_text()
    ln, f = block_rows(text, "FS", 6)[3]
    lines = text.split("\n")[:ln]
    lines[-1] = ",".join(lines[-1].split(",")[:3]) + ",1.3"
    rs = reasons_of("\n".join(lines))
    assert rs[0] == {"file": "S/tumble/OA/T+20/cycle1.csv", "line": ln,
                     "message": "row has 4 fields, expected 5 (file cut short?)"}
    assert "FS position 7" in rs[1]["message"] and "BS position 1 missing" in rs[1]["message"]


def test_cut_at_a_line_end():
    text = cycle_text()
    ln, _ = block_rows(text, "FS", 9)[-1]
    (r,) = reasons_of("\n".join(text.split("\n")[:ln]) + "\n")
    assert r["line"] == ln and "back stroke BS (all positions) missing" in r["message"]
    assert "cut short" in r["message"]
    (r,) = reasons_of("\n".join(text.split("\n")[:ln + N]) + "\n")  # BS position 9 complete
    assert r["line"] == ln + N
    assert r["message"].endswith("with BS position 8, BS position 7, BS position 6, BS position "
                                 "5, BS position 4, BS position 3, BS position 2, BS position 1 "
                                 "missing (file cut short?)")


# --- structure -----------------------------------------------------------------------------

def remove_rows(text, pred):
    keep = {ln for ln, f in data_lines(text) if pred(f)}
    return "\n".join(s for i, s in enumerate(text.split("\n"), 1) if i not in keep)


def test_missing_position_names_it_and_where():
    text = cycle_text()
    next_line = block_rows(text, "FS", 6)[0][0] - N  # after removing 20 rows
    (r,) = reasons_of(remove_rows(text, lambda f: f[2] == "FS" and f[1] == "5"))
    assert r["message"].startswith("FS position 5 is missing") and r["line"] == next_line


def test_missing_stroke():
    (r,) = reasons_of(remove_rows(cycle_text(), lambda f: f[2] == "FS"))
    assert "forward stroke FS is missing" in r["message"]


def test_repeated_block():
    text = cycle_text()
    rows6 = block_rows(text, "FS", 6)
    for ln, _ in rows6:  # FS 4, FS 5, then FS 4 again instead of FS 6
        text = set_field(text, ln, 1, "4")
    rs = reasons_of(text)
    assert rs[0]["message"].startswith("FS position 6 is missing")
    assert rs[1] == {"file": "S/tumble/OA/T+20/cycle1.csv", "line": rows6[0][0],
                     "message": "block FS position 4 recorded a second time (repeated block)"}


def test_blocks_out_of_order():
    text = cycle_text()
    rows2, rows3 = block_rows(text, "FS", 2), block_rows(text, "FS", 3)
    for ln, _ in rows2:  # positions 2 and 3 swapped, time still increasing
        text = set_field(text, ln, 1, "3")
    for ln, _ in rows3:
        text = set_field(text, ln, 1, "2")
    (r,) = reasons_of(text)
    assert "block FS position 3 is out of order" in r["message"] and r["line"] == rows2[0][0]


def test_bad_position_and_stroke_values():
    text = cycle_text()
    l1, _ = data_lines(text)[3]
    l2, _ = data_lines(text)[4]
    text = set_field(set_field(text, l1, 1, "10"), l2, 2, "XS")
    rs = reasons_of(text)
    assert [(r["line"], r["message"].split()[0]) for r in rs] == [(l1, "position"),
                                                                  (l2, "stroke")]


def test_block_with_too_few_readings():
    text = cycle_text()
    rows = block_rows(text, "BS", 3)
    drop = {ln for ln, _ in rows[3:]}
    text = "\n".join(s for i, s in enumerate(text.split("\n"), 1) if i not in drop)
    (r,) = reasons_of(text)
    assert r["line"] == rows[0][0]
    assert "BS position 3" in r["message"] and "3 valid readings" in r["message"]
    assert "at least 5 required" in r["message"]


# --- readings: overload, out of range, spikes, settling ------------------------------------

def test_overload_and_out_of_range_excluded_and_counted():
    text = cycle_text()
    rows = block_rows(text, "FS", 3)
    for ln, _ in rows[:3]:
        text = set_field(text, ln, 3, "9.90000000E+37")
    text = set_field(text, rows[5][0], 3, "-12.5")  # beyond the 10 V range
    cd = parse(text)
    fs = cd.strokes["FS"]
    assert (fs.n_overload, fs.n_out_of_range) == (3, 1)
    assert fs.n_used[2] == N - 4
    kept = [float(f[3]) for i, (_, f) in enumerate(rows) if i not in (0, 1, 2, 5)]
    assert fs.mean_V[2] == pytest.approx(np.mean(kept), abs=1e-12)


def test_block_rejected_only_when_too_few_valid_readings_remain():
    text = cycle_text()
    rows = block_rows(text, "BS", 7)
    for ln, _ in rows[:N - 5]:
        text = set_field(text, ln, 3, "9.90000000E+37")
    assert parse(text).strokes["BS"].n_used[6] == 5          # exactly the minimum: kept
    text = set_field(text, rows[N - 5][0], 3, "9.90000000E+37")
    (r,) = reasons_of(text)
    assert r["line"] == rows[0][0] and "4 valid readings" in r["message"]
    assert "16 overload" in r["message"]


def test_spikes_removed_robustly_and_counted():
    text = cycle_text()
    rows = block_rows(text, "FS", 2)
    for i in (4, 11):
        text = set_field(text, rows[i][0], 3, f"{float(rows[i][1][3]) + 0.004:.8f}")
    cd = parse(text)
    fs = cd.strokes["FS"]
    assert fs.n_spikes == 2 and fs.n_used[1] == N - 2
    kept = [float(f[3]) for i, (_, f) in enumerate(rows) if i not in (4, 11)]
    assert fs.mean_V[1] == pytest.approx(np.mean(kept), abs=1e-12)


def transient_text(amplitude_V=2e-3, tau_s=3.0, stroke="FS", pos=4):
    text = cycle_text()
    rows = block_rows(text, stroke, pos)
    t0 = float(rows[0][1][0])
    for ln, f in rows:
        v = float(f[3]) + amplitude_V * np.exp(-(float(f[0]) - t0) / tau_s)
        text = set_field(text, ln, 3, f"{v:.8f}")
    return text, rows


def test_unsettled_block_flagged_by_default():
    text, rows = transient_text()
    cd = parse(text)
    assert cd.strokes["FS"].unsettled == [4] and cd.strokes["FS"].n_trimmed == 0


def test_unsettled_block_trimmed_per_config():
    text, rows = transient_text()
    cd = parse(text, {**CFG, "settle_action": "trim"})
    fs = cd.strokes["FS"]
    assert fs.unsettled == [4] and 0 < fs.n_trimmed < N - CFG["min_readings"]
    # what remains has settled: its mean is close to the undisturbed block's mean
    clean = expected_means(cycle_text())[("FS", 4)]
    raw = expected_means(text)[("FS", 4)]
    assert abs(fs.mean_V[3] - clean) < 0.1 * abs(raw - clean)


def test_unsettled_block_rejected_per_config():
    text, rows = transient_text()
    (r,) = reasons_of(text, {**CFG, "settle_action": "reject"})
    assert r["line"] == rows[0][0] and "has not settled" in r["message"]


def test_block_that_never_settles_is_rejected_when_trimming():
    text = cycle_text()
    rows = block_rows(text, "BS", 2)
    for k, (ln, f) in enumerate(rows):  # a steady ramp of 1 mV over the block
        text = set_field(text, ln, 3, f"{float(f[3]) + 5e-5 * k:.8f}")
    (r,) = reasons_of(text, {**CFG, "settle_action": "trim"})
    assert "BS position 2" in r["message"] and "trimming" in r["message"]


# --- stability / ramp records ----------------------------------------------------------------

def record_text(n=50):
    t = np.arange(n, dtype=float)
    return "time_s,voltage_V,temp_C\n" + "".join(f"{x:.1f},0.004{int(x) % 7},20.01\n"
                                                 for x in t)


def test_record_overload_counted_and_few_valid_rejected():
    lines = record_text().split("\n")
    lines[5] = "4.0,9.90000000E+37,20.01"
    rec = stand_files.parse_record("\n".join(lines).encode(), "S/stability/launch1.csv", RANGE_V)
    assert rec["n_overload"] == 1 and rec["time_s"].size == 49 and 4.0 not in rec["time_s"]
    with pytest.raises(InputError) as e:
        stand_files.parse_record(record_text(8).encode(), "S/stability/launch2.csv", RANGE_V)
    assert "only 8 valid readings" in e.value.reasons[0]["message"]


def test_record_cut_short_rejected():
    text = record_text()[:-3]
    with pytest.raises(InputError) as e:
        stand_files.parse_record(text.encode(), "S/stability/launch1.csv", RANGE_V)
    assert e.value.reasons[0]["line"] == 51 and "cut short" in e.value.reasons[0]["message"]


def test_input_error_survives_pickling_with_its_reasons():
    """Worker processes (validation study, multiprocessing) send data faults to the parent."""
    import pickle

    reasons = [{"file": "AL15-1/tumble/OA/T+20/cycle1.csv", "line": 7, "message": "bad value"},
               {"file": None, "line": None, "message": "second reason"}]
    e = pickle.loads(pickle.dumps(InputError(reasons)))
    assert isinstance(e, InputError) and e.reasons == reasons
    assert str(e) == "bad value; second reason"
