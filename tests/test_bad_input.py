"""Acceptance test of issue 6: a test archive with every kind of bad input.

One Snakemake run (conftest.damaged_run, shared with tests/test_hostile_archive.py, whose
lots are in the same archive) on an archive built from simulator output plus targeted
corruptions.  Each case is one serial (or one lot); its
expected outcome is written down here from the corruption made, with the
file and line the corruption is on (the line numbers are found by the test in
the file it changed, not taken from the pipeline):

* accepted serials get results.json + certificate.pdf with the exclusions
  counted;
* rejected serials are in rejected.json (validated against the spec's schema)
  and in the lot summary, with every reason, and have no results.json or
  certificate.pdf;
* a lot whose lot.yaml is bad is reported as a whole; the other lots go on.
"""
import csv
import hashlib
import json
import re
import shutil
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from _contracts import assert_reasons, spec_schema, spec_schema_with_additions  # noqa: E402

from accelcal import simulate

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": True}
LOT = "LBAD-1"
OVERLOAD = "9.90000000E+37"


# --- editing helpers (independent of accelcal.ingest) -------------------------------------

class CSVFile:
    """A cycle file as a list of lines; ``rows(stroke, pos)`` gives (1-based line, fields)."""

    def __init__(self, path):
        self.path = Path(path)
        self.lines = self.path.read_text().split("\n")

    def data(self):
        hdr = next(i for i, s in enumerate(self.lines) if not s.startswith("#"))
        return [(i + 1, self.lines[i].split(",")) for i in range(hdr + 1, len(self.lines))
                if self.lines[i]]

    def rows(self, stroke, pos):
        return [(ln, f) for ln, f in self.data() if f[2] == stroke and f[1] == str(pos)]

    def set(self, line, col, value):
        f = self.lines[line - 1].split(",")
        f[col] = value
        self.lines[line - 1] = ",".join(f)

    def get(self, line, col):
        return self.lines[line - 1].split(",")[col]

    def save(self, text=None):
        self.path.write_text("\n".join(self.lines) if text is None else text)


def rel(serial, *parts):
    return "/".join((serial,) + parts)


# --- the cases ------------------------------------------------------------------------------
# each returns the expected reasons [(file, line, substring)] or "accepted" (+ checks)

def c_cut_inside_number(d, s):
    f = CSVFile(d / "tumble/OA/T+80/cycle2.csv")
    ln, _ = f.rows("BS", 4)[7]
    lines = f.lines[:ln]
    lines[-1] = lines[-1][:-2]              # temp_C loses its last digits, still parses
    assert len(lines[-1].split(",")) == 5
    f.save("\n".join(lines))
    fr = rel(s, "tumble/OA/T+80/cycle2.csv")
    return [(fr, ln, "no line end"),
            (fr, ln, "BS position 3, BS position 2, BS position 1 missing")]


def c_cut_inside_field(d, s):
    f = CSVFile(d / "tumble/OA/T-40/cycle1.csv")
    ln, _ = f.rows("FS", 6)[2]
    lines = f.lines[:ln]
    lines[-1] = ",".join(lines[-1].split(",")[:3]) + ",1.2"
    f.save("\n".join(lines))
    return [(rel(s, "tumble/OA/T-40/cycle1.csv"), ln, "row has 4 fields, expected 5 (file cut "
             "short?)"), (rel(s, "tumble/OA/T-40/cycle1.csv"), ln - 1, "FS position 7")]


def c_cut_at_line_end(d, s):
    f = CSVFile(d / "tumble/PA/T+20/cycle3.csv")
    ln, _ = f.rows("FS", 9)[-1]
    f.save("\n".join(f.lines[:ln]) + "\n")
    return [(rel(s, "tumble/PA/T+20/cycle3.csv"), ln, f"file ends after line {ln}")]


def c_header_names(d, s):
    f = CSVFile(d / "tumble/OA/T+20/cycle1.csv")
    hdr = next(i for i, x in enumerate(f.lines) if not x.startswith("#"))
    f.lines[hdr] = f.lines[hdr].replace("voltage_V", "volts")
    f.save()
    return [(rel(s, "tumble/OA/T+20/cycle1.csv"), hdr + 1, "header is")]


def c_column_count(d, s):
    f = CSVFile(d / "tumble/PA/T+80/cycle2.csv")
    ln, _ = f.data()[123]
    f.lines[ln - 1] += ",0"
    f.save()
    return [(rel(s, "tumble/PA/T+80/cycle2.csv"), ln, "row has 6 fields, expected 5")]


def c_non_numeric(d, s):
    f = CSVFile(d / "tumble/OA/T+20/cycle3.csv")
    ln, _ = f.data()[77]
    f.set(ln, 3, "1.23O")
    f.save()
    return [(rel(s, "tumble/OA/T+20/cycle3.csv"), ln, "voltage_V value '1.23O' is not a finite")]


def c_nan_value(d, s):
    f = CSVFile(d / "tumble/OA/T-40/cycle3.csv")
    ln, _ = f.data()[200]
    f.set(ln, 4, "NaN")
    f.save()
    return [(rel(s, "tumble/OA/T-40/cycle3.csv"), ln, "temp_C value 'NaN' is not a finite")]


def c_duplicated_row(d, s):
    f = CSVFile(d / "tumble/OA/T+80/cycle1.csv")
    ln, _ = f.data()[55]
    f.lines.insert(ln, f.lines[ln - 1])
    f.save()
    return [(rel(s, "tumble/OA/T+80/cycle1.csv"), ln + 1, "duplicated row")]


def c_rows_out_of_order(d, s):
    f = CSVFile(d / "tumble/PA/T-40/cycle2.csv")
    ln, _ = f.data()[150]
    f.lines[ln - 1], f.lines[ln] = f.lines[ln], f.lines[ln - 1]
    f.save()
    return [(rel(s, "tumble/PA/T-40/cycle2.csv"), ln + 1, "time goes backwards")]


def c_time_backwards(d, s):
    f = CSVFile(d / "tumble/OA/T+20/cycle2.csv")
    ln, _ = f.data()[260]
    f.set(ln, 0, "12.0")
    f.save()
    return [(rel(s, "tumble/OA/T+20/cycle2.csv"), ln, "time goes backwards")]


def c_missing_stroke(d, s):
    f = CSVFile(d / "tumble/OA/T+80/cycle3.csv")
    drop = {ln for ln, x in f.data() if x[2] == "BS"}
    f.save("\n".join(x for i, x in enumerate(f.lines, 1) if i not in drop))
    last = CSVFile(f.path).data()[-1][0]
    f2 = CSVFile(d / "tumble/PA/T+80/cycle3.csv")
    drop = {ln for ln, x in f2.data() if x[2] == "FS"}
    f2.save("\n".join(x for i, x in enumerate(f2.lines, 1) if i not in drop))
    return [(rel(s, "tumble/OA/T+80/cycle3.csv"), last, f"file ends after line {last} with "
             "the back stroke BS (all positions) missing"),
            (rel(s, "tumble/PA/T+80/cycle3.csv"), None, "forward stroke FS is missing")]


def c_missing_position(d, s):
    f = CSVFile(d / "tumble/OA/T-40/cycle2.csv")
    rows5, rows6 = f.rows("FS", 5), f.rows("FS", 6)
    drop = {ln for ln, _ in rows5}
    f.save("\n".join(x for i, x in enumerate(f.lines, 1) if i not in drop))
    return [(rel(s, "tumble/OA/T-40/cycle2.csv"), rows6[0][0] - len(rows5),
             "FS position 5 is missing")]


def c_few_readings(d, s):
    f = CSVFile(d / "tumble/PA/T+20/cycle1.csv")
    rows = f.rows("BS", 3)
    drop = {ln for ln, _ in rows[3:]}
    f.save("\n".join(x for i, x in enumerate(f.lines, 1) if i not in drop))
    return [(rel(s, "tumble/PA/T+20/cycle1.csv"), rows[0][0],
             "BS position 3 (lines")]


def c_missing_required_run(d, s):
    shutil.rmtree(d / "tumble/OA/T-40")
    return [(rel(s, "tumble/OA/T-40"), None, "missing run tumble/OA/T-40 required by the test "
             "programme")]


def c_pa_incomplete(d, s):
    shutil.rmtree(d / "tumble/PA/T-40")
    return [(rel(s, "tumble/PA/T-40"), None, "missing run tumble/PA/T-40 required because mount "
             "PA was tested")]


def c_few_cycles(d, s):
    (d / "tumble/OA/T+80/cycle3.csv").unlink()
    return [(rel(s, "tumble/OA/T+80"), None, "run tumble/OA/T+80 has 2 cycle files, 3 required")]


def c_overload_too_many(d, s):
    f = CSVFile(d / "tumble/OA/T+20/cycle2.csv")
    rows = f.rows("FS", 7)
    for ln, _ in rows[:len(rows) - 3]:
        f.set(ln, 3, OVERLOAD)
    f.save()
    return [(rel(s, "tumble/OA/T+20/cycle2.csv"), rows[0][0],
             f"3 valid readings after excluding {len(rows) - 3} overload")]


def c_unstable_temperature(d, s):
    f = CSVFile(d / "tumble/OA/T+80/cycle3.csv")
    data = f.data()
    # the chamber drifts by 8 degC during the cycle and the item's output follows it (the
    # simulator's betaT1 and lambdaT1): an effect on K1 far beyond U, so the run is rejected
    # (a drift whose effect stays below U is corrected and flagged: tests/test_drift.py)
    beta, lam, K1, R = 460e-6, -3.9e-5, 1.3, 1000.0
    for k, (ln, x) in enumerate(data):
        dT = 8.0 * k / len(data)
        f.set(ln, 4, f"{float(x[4]) + dT:.3f}")
        f.set(ln, 3, f"{float(x[3]) * (1 + beta * dT) + K1 * lam * dT * R * 1e-3:.8f}")
    f.save()
    return [(rel(s, "tumble/OA/T+80"), None, "run tumble/OA/T+80: the chamber temperature "
             "drifted at")]


def c_reversed_mount(d, s):
    """Mounted IA down: the attitude at position J is that of position J + 4."""
    for c in (1, 2, 3):
        f = CSVFile(d / f"tumble/OA/T+20/cycle{c}.csv")
        for st in ("FS", "BS"):
            volts = {j: [x[3] for _, x in f.rows(st, j)] for j in range(1, 10)}
            for j in range(1, 10):
                src = (j - 1 + 4) % 8 + 1
                for (ln, _), v in zip(f.rows(st, j), volts[src]):
                    f.set(ln, 3, v)
        f.save()
    return [(rel(s, "tumble/OA/T+20"), None, "mounted reversed")]


def c_residual(d, s):
    f = CSVFile(d / "tumble/OA/T+80/cycle1.csv")
    for ln, x in f.rows("FS", 3):  # the head slipped: one block off by ~8 mg
        f.set(ln, 3, f"{float(x[3]) + 0.01:.8f}")
    f.save()
    return [(rel(s, "tumble/OA/T+80"), None, "do not fit the calibration model")]


def c_absurd_resistor(d, s):
    return [(rel(s, f"tumble/{m}/T{t:+d}"), None, "far outside the plausible range")
            for m in ("OA", "PA") for t in (-40, 20, 80)]


def c_launch_gap(d, s):
    (d / "stability/launch2.csv").unlink()
    return [(rel(s, "stability"), None, "launch2.csv missing")]


def c_several_problems(d, s):
    out = c_nan_value(d, s) + c_pa_incomplete(d, s)
    f = CSVFile(d / "stability/launch1.csv")
    ln, _ = f.data()[10]
    f.set(ln, 1, "--")
    f.save()
    return out + [(rel(s, "stability/launch1.csv"), ln, "voltage_V value '--'")]


# accepted, with what must be counted in results.json (mount, setpoint) -> counts
def a_good(d, s):
    return {}


def a_oa_only(d, s):
    shutil.rmtree(d / "tumble/PA")
    return {}


def a_overload_counted(d, s):
    f = CSVFile(d / "tumble/OA/T+20/cycle1.csv")
    for ln, _ in f.rows("FS", 2)[:3]:
        f.set(ln, 3, OVERLOAD)
    for ln, _ in f.rows("BS", 6)[4:6]:
        f.set(ln, 3, "11.5")                 # beyond the 10 V voltmeter range
    f.save()
    return {("OA", 20): {"n_overload": 3, "n_out_of_range": 2, "n_spikes": 0}}


def a_spikes_counted(d, s):
    f = CSVFile(d / "tumble/OA/T-40/cycle2.csv")
    for st, j, k in (("FS", 2, 3), ("FS", 8, 10), ("BS", 5, 0), ("BS", 1, 17)):
        ln, x = f.rows(st, j)[k]
        f.set(ln, 3, f"{float(x[3]) + 0.005:.8f}")
    f.save()
    return {("OA", -40): {"n_overload": 0, "n_out_of_range": 0, "n_spikes": 4}}


def a_unsettled_flagged(d, s):
    f = CSVFile(d / "tumble/OA/T+20/cycle2.csv")
    rows = f.rows("BS", 6)
    t0 = float(rows[0][1][0])
    for ln, x in rows:
        f.set(ln, 3, f"{float(x[3]) + 2e-3 * np.exp(-(float(x[0]) - t0) / 3.0):.8f}")
    f.save()
    return {("OA", 20): {"n_unsettled_blocks": 1}}


REJECT = {
    "CUT-NUMBER": c_cut_inside_number, "CUT-FIELD": c_cut_inside_field,
    "CUT-LINE": c_cut_at_line_end, "HEADER": c_header_names, "COLUMNS": c_column_count,
    "NONNUMERIC": c_non_numeric, "NAN": c_nan_value, "DUPROW": c_duplicated_row,
    "ORDER": c_rows_out_of_order, "TIMEBACK": c_time_backwards,
    "NOSTROKE": c_missing_stroke, "NOPOSITION": c_missing_position,
    "FEWREADINGS": c_few_readings, "NORUN": c_missing_required_run,
    "PA-INCOMPLETE": c_pa_incomplete, "FEWCYCLES": c_few_cycles,
    "OVERLOADED": c_overload_too_many, "TEMP-UNSTABLE": c_unstable_temperature,
    "REVERSED": c_reversed_mount, "RESIDUAL": c_residual, "ABSURD": c_absurd_resistor,
    "LAUNCHGAP": c_launch_gap, "SEVERAL": c_several_problems,
}
ACCEPT = {"GOOD": a_good, "OA-ONLY": a_oa_only, "OVERLOAD": a_overload_counted,
          "SPIKES": a_spikes_counted, "UNSETTLED": a_unsettled_flagged}
PREFIX = "AL15-"


def lot_yaml(lot, entries, test_date="2026-12-01", voltmeter_due="2027-05-30"):
    txt = simulate.lot_yaml_text(lot, entries, {**simulate.DEFAULT_STAND, **FAST_STAND},
                                 test_date=test_date)
    return txt.replace("calibration_due: 2027-05-30", f"calibration_due: {voltmeter_due}")


def yaml_line(text, needle):
    return next(i for i, s in enumerate(text.split("\n"), 1) if needle in s)


def make_own_copy(d, serial):
    """A comment line naming the serial atop every CSV of a copied serial: the copies are
    then not byte-identical (which the pipeline flags as a copy error on the stand)."""
    for p in sorted(Path(d).rglob("*.csv")):
        p.write_text(f"# copy for {serial}\n" + p.read_text())


def tree_hashes(root):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


LOTS = [LOT, "LOT-OVERDUE", "LOT-PYTAG", "LOT-SCHEMA", "LOT-TYPO", "LOT-VERSION"]


def own_hashes(arch):
    """tree_hashes of this module's lots of the shared archive."""
    return {lot: tree_hashes(Path(arch) / lot) for lot in LOTS}


@pytest.fixture(scope="module")
def run(damaged_run):
    """This module's view of the session's run on damaged input (conftest.damaged_run):
    its archive also holds the lots of tests/test_hostile_archive.py (``other_lots``)."""
    return {**damaged_run["bad"], "arch": damaged_run["arch"], "res": damaged_run["res"],
            "other_lots": damaged_run["hostile"]["lots"]}


def build_lots(base, arch):
    """Write this module's lots into ``arch`` (scratch files under ``base``); returns the
    expected outcomes, lot.yaml of LBAD-1, ``base`` (the PYTAG payload would write
    there) and ``before`` (:func:`own_hashes`)."""
    scratch = base / "scratch"
    truths = simulate.write_lot(scratch, "BASE", n_serials=1, seed=61, stand=FAST_STAND)
    (src_name, tr), = truths.items()
    src = scratch / "BASE" / src_name
    R = tr["sense_resistor_ohm"]
    lot_dir = arch / LOT
    expected, entries = {}, []
    cases = list(REJECT.items())
    for k, case in enumerate(ACCEPT.items()):   # the costly serials spread over both batch jobs
        cases.insert(5 * k, case)
    for name, fn in cases:
        s = PREFIX + name
        shutil.copytree(src, lot_dir / s)
        make_own_copy(lot_dir / s, s)
        expected[s] = fn(lot_dir / s, s)
        entries.append((s, 10.0 if name == "ABSURD" else R))
    # lot.yaml-level cases of this lot
    shutil.copytree(src, lot_dir / (PREFIX + "TWICE"))
    shutil.copytree(src, lot_dir / (PREFIX + "STRAY"))            # not listed: a warning
    entries += [(PREFIX + "TWICE", R), (PREFIX + "TWICE", R), ("../" + PREFIX + "GOOD", R),
                (PREFIX + "NOFOLDER", R)]
    text = lot_yaml(LOT, entries)
    (lot_dir / "lot.yaml").write_text(text)
    lines = [i for i, x in enumerate(text.split("\n"), 1) if "serial: " in x and "{" in x
             and "role" not in x]
    idx = {n: lines[i] for i, (n, _) in enumerate(entries)}  # last line of each name
    expected[PREFIX + "TWICE"] = [("lot.yaml", idx[PREFIX + "TWICE"], "listed twice")]
    expected["../" + PREFIX + "GOOD"] = [("lot.yaml", idx["../" + PREFIX + "GOOD"],
                                         "is not allowed")]
    expected[PREFIX + "NOFOLDER"] = [(PREFIX + "NOFOLDER", None, "no data folder")]

    # other lots: bad lot.yaml (whole lot reported), equipment overdue
    good = lot_yaml("X", [(PREFIX + "00001", R)])
    bad_lots = {
        "LOT-SCHEMA": good.replace("operator: I. Petrenko\n", "")
                          .replace("g_local_m_s2: 9.8106", 'g_local_m_s2: "9.8106"'),
        "LOT-VERSION": good.replace("format_version: 1", "format_version: 2"),
        # issue 23: a misspelt limit beside the real one is refused by name
        "LOT-TYPO": good.replace("    voltmeter_range_V: 10\n",
                                 "    voltmeter_range_V: 10\n    voltmeter_pct_of_rnage: 0.0005\n"),
        "LOT-PYTAG": good.replace("product: AL-15", "product: !!python/object/apply:os.system "
                                  f"['touch {base}/pwned']"),
    }
    for lot, txt in bad_lots.items():
        (arch / lot).mkdir(parents=True)
        (arch / lot / "lot.yaml").write_text(txt.replace("lot: X", f"lot: {lot}"))
        shutil.copytree(src, arch / lot / (PREFIX + "00001"))
    od = arch / "LOT-OVERDUE"
    od.mkdir()
    (od / "lot.yaml").write_text(lot_yaml("LOT-OVERDUE", [(PREFIX + "00001", R)],
                                          voltmeter_due="2026-11-15"))
    shutil.copytree(src, od / (PREFIX + "00001"))

    assert sorted(p.name for p in arch.iterdir() if p.name in LOTS) == sorted(LOTS)
    return {"base": base, "expected": expected, "before": own_hashes(arch), "lot_yaml": text,
            "lots": LOTS}


def rejected(run, lot=LOT):
    rej = json.loads((run["res"] / lot / "rejected.json").read_text())
    jsonschema.validate(rej, spec_schema("rejected.schema.json"))
    return {r["serial"]: r["reasons"] for r in rej}


def summary_rows(run, lot=LOT):
    return list(csv.DictReader(open(run["res"] / lot / "lot-summary.csv")))


@pytest.mark.parametrize("name", sorted(REJECT) + ["TWICE", "NOFOLDER", "../AL15-GOOD"])
def test_rejected_serial_with_its_reasons(run, name):
    s = name if name.startswith("..") else PREFIX + name
    rej = rejected(run)
    assert s in rej, f"{s} not rejected"
    got = rej[s]
    assert_reasons(got, run["expected"][s])
    # no results and no certificate for it, wherever the name would point
    out = run["res"] / LOT / s
    assert not (out / "results.json").exists() and not (out / "certificate.pdf").exists()
    row = [r for r in summary_rows(run) if r["serial"] == s]
    assert len(row) == 1 and row[0]["status"] == "rejected"
    assert got[0]["message"] in row[0]["reasons"]


@pytest.mark.parametrize("name", sorted(ACCEPT))
def test_accepted_serial_certified_with_counts(run, name):
    s = PREFIX + name
    assert s not in rejected(run)
    d = run["res"] / LOT / s
    r = json.loads((d / "results.json").read_text())
    # a characteristic not assessed (mount PA not tested) needs the documented addition
    na = any(c["verdict"] == "not assessed" for c in r["conformity"])
    jsonschema.Draft202012Validator(spec_schema_with_additions("results.schema.json") if na
                                    else spec_schema("results.schema.json")).validate(r)
    pdf = (d / "certificate.pdf").read_bytes()
    assert pdf.startswith(b"%PDF") and pdf.rstrip().endswith(b"%%EOF")
    per = {(p["mount"], p["setpoint_C"]): p["excluded_readings"] for p in r["per_temperature"]}
    for key, counts in run["expected"][s].items():
        for k, v in counts.items():
            assert per[key][k] == v, (key, k, per[key])
    others = [c for key, c in per.items() if key not in run["expected"][s]]
    assert all(c["n_overload"] == c["n_out_of_range"] == c["n_spikes"] == 0 for c in others)


def test_the_suites_snakemake_runs_make_one_monte_carlo_batch(run):
    """tests/fast-config.yaml reaches the jobs (_shared.snakemake_cmd): one batch of
    mc_draws, not the adaptive procedure (which conftest.shared_run keeps)."""
    r = json.loads((run["res"] / LOT / (PREFIX + "GOOD") / "results.json").read_text())
    mc = r["uncertainty_budget"]["monte_carlo"]
    assert mc["adaptive"] is False and mc["batches"] == 1 and mc["converged"] is None
    assert mc["draws"] == mc["batch_draws"] == 10000


def test_spike_counts_appear_on_the_certificate(run):
    from pypdf import PdfReader

    text = " ".join(p.extract_text() for p in
                    PdfReader(run["res"] / LOT / (PREFIX + "SPIKES") / "certificate.pdf").pages)
    assert "spikes" in text
    # the run table row of OA -40 carries the 4 removed spikes: (run, temperatures...,
    # cycles 3 · strokes 6, excluded overload 0 · out of range 0 · spikes 4, rms residual)
    assert re.search(r"^OA\s+[-−]40\s.*\s3\s*·\s*6\s+0\s*·\s*0\s*·\s*4\s+[\d.]+\s*$", text,
                     re.M), text[:3000]


def test_absent_pa_mount_is_not_tested(run):
    r = json.loads((run["res"] / LOT / (PREFIX + "OA-ONLY") / "results.json").read_text())
    c = r["coefficients"]
    for k in ("MP", "deltaP", "gammaPT1", "gammaPT2"):
        assert c[k]["value"] is None and "PA not tested" in c[k]["reason"], (k, c[k])
    for k in ("K1", "MO", "deltaO", "deltaIP"):
        assert c[k]["value"] is not None
    assert {p["mount"] for p in r["per_temperature"]} == {"OA"}


def test_unsettled_block_is_noted(run):
    notes = []
    for p in (run["res"] / ".accelcal" / "batches").glob("batch*.json"):   # batch manifests
        for g in json.loads(p.read_text())["groups"]:
            for st in g["serials"]:
                if st["serial"] == PREFIX + "UNSETTLED":
                    notes = st["notes"]
    assert len(notes) == 1 and "tumble/OA/T+20/cycle2.csv: BS position 6 had not settled" \
        in notes[0] and "flagged" in notes[0]
    from pypdf import PdfReader

    pdf = PdfReader(run["res"] / LOT / (PREFIX + "UNSETTLED") / "certificate.pdf")
    text = re.sub(r"\s+", " ", " ".join(p.extract_text() for p in pdf.pages))
    # a quality flag (issue 11) in results.json, on the certificate in words, in the summary
    r = json.loads((run["res"] / LOT / (PREFIX + "UNSETTLED") / "results.json").read_text())
    fl = [f for f in r["quality_flags"] if f["code"] == "settling"]
    assert len(fl) == 1 and fl[0]["file"] == rel(PREFIX + "UNSETTLED",
                                                 "tumble/OA/T+20/cycle2.csv")
    assert "BS position 6" in fl[0]["message"]
    assert "Readings still settling" in text and "BS position 6" in text
    row = [x for x in summary_rows(run) if x["serial"] == PREFIX + "UNSETTLED"][0]
    assert "settling" in row["flags"].split(";")


def test_every_listed_serial_is_in_the_summary_once(run):
    rows = summary_rows(run)
    names = [r["serial"] for r in rows]
    listed = list(dict.fromkeys(n for n, _ in [(s, 0) for s in run["expected"]]))
    assert sorted(names) == sorted(listed)
    acc = {r["serial"] for r in rows if r["status"] == "accepted"}
    assert acc == {PREFIX + n for n in ACCEPT}
    assert set(rejected(run)) == set(listed) - acc


def test_unlisted_data_folder_is_a_summary_warning_only(run):
    html = (run["res"] / LOT / "lot-summary.html").read_text()
    assert "data folder AL15-STRAY/ is not listed in lot.yaml" in html
    assert PREFIX + "STRAY" not in rejected(run)
    assert not (run["res"] / LOT / (PREFIX + "STRAY")).exists()


def test_bad_name_never_became_a_path(run):
    # "../AL15-GOOD" would point at results/AL15-GOOD, next to the lot folders
    assert not (run["res"] / (PREFIX + "GOOD")).exists()
    assert sorted(p.name for p in run["res"].iterdir() if p.is_dir() and not p.name.startswith(
        ".") and p.name not in run["other_lots"]) == sorted(
        [LOT, "LOT-OVERDUE", "LOT-PYTAG", "LOT-SCHEMA", "LOT-TYPO", "LOT-VERSION"])


@pytest.mark.parametrize("lot, expect", [
    ("LOT-SCHEMA", [(None, "'operator' is a required property"),
                    ("g_local_m_s2: ", "stand/g_local_m_s2: '9.8106' is not of type 'number'")]),
    ("LOT-VERSION", [("format_version", "unknown format_version 2")]),
    ("LOT-PYTAG", [("product:", "python/object/apply:os.system")]),
    ("LOT-TYPO", [("voltmeter_pct_of_rnage", "unknown key 'voltmeter_pct_of_rnage' under "
                   "stand/uncertainty (did you mean voltmeter_pct_of_range?)")]),
])
def test_bad_lot_yaml_reports_the_whole_lot(run, lot, expect):
    rej = json.loads((run["res"] / lot / "rejected.json").read_text())
    jsonschema.validate(rej, spec_schema("rejected.schema.json"))
    assert len(rej) == 1 and rej[0]["serial"] == "(whole lot)"
    text = (run["arch"] / lot / "lot.yaml").read_text()
    for needle, msg in expect:
        line = None if needle is None else yaml_line(text, needle)
        assert any(r["file"] == "lot.yaml" and msg in r["message"]
                   and (needle is None or r["line"] == line) for r in rej[0]["reasons"]), rej
    assert not list((run["res"] / lot).rglob("results.json"))
    assert "rejected" in (run["res"] / lot / "lot-summary.csv").read_text()


def test_python_tag_was_not_executed(run):
    assert not (run["base"] / "pwned").exists()


def test_overdue_equipment_blocks_the_certificate(run):
    rej = rejected(run, "LOT-OVERDUE")
    (reason,) = rej[PREFIX + "00001"]
    text = (run["arch"] / "LOT-OVERDUE" / "lot.yaml").read_text()
    assert reason["file"] == "lot.yaml" and reason["line"] == yaml_line(text, "2026-11-15")
    assert "voltmeter Agilent 34401A" in reason["message"]
    assert "calibration was due 2026-11-15, before the test date 2026-12-01" in reason["message"]
    assert not (run["res"] / "LOT-OVERDUE" / (PREFIX + "00001") / "certificate.pdf").exists()


def test_archive_unchanged(run):
    # this module's lots (the whole shared archive, every entry of every kind:
    # tests/test_hostile_archive.py's test_archive_unchanged)
    assert own_hashes(run["arch"]) == run["before"]


# --- lot.yaml unit cases (no Snakemake): always a LotError with a line, never a crash ---------

def good_lot_text():
    return lot_yaml("LU-1", [("AL15-00001", 1000.0)])


@pytest.mark.parametrize("edit, needle, message", [
    (lambda t: t.replace("test_date: 2026-12-01", "test_date: 2026-13-45"), None,
     "invalid value"),
    (lambda t: t.replace("test_date: 2026-12-01", 'test_date: "2026-02-30"'), "test_date",
     "'2026-02-30' is not a valid date"),
    (lambda t: t.replace("calibration_due: 2027-01-15", 'calibration_due: "soon"'), "soon",
     "does not match"),
    (lambda t: t.replace("g_local_m_s2: 9.8106", "g_local_m_s2: 98.106"), "g_local_m_s2",
     "98.106 is greater than the maximum of 9.9"),
    (lambda t: t.replace("format_version: 1\n", ""), None, "missing format_version"),
    (lambda t: t.replace("format_version: 1", 'format_version: "1"'), "format_version",
     "unknown format_version '1'"),
    (lambda t: t.replace("format_version: 1", "format_version: true"), "format_version",
     "unknown format_version True"),
    (lambda t: t.replace("lot: LU-1", "lot: 'LU 1/x'"), "lot:", "does not match"),
    (lambda t: t.replace("  uncertainty:", "  uncertainty: 3\n  x:"), "uncertainty: 3",
     "3 is not of type 'object'"),
    (lambda t: t.replace("serials:\n", "serials: []\n").split("  - {serial")[0],
     "serials: []", "should be non-empty"),
    (lambda t: t + "  - [unclosed\n", None, "not valid YAML"),
    (lambda t: "- just\n- a list\n", None, "not a mapping"),
    (lambda t: "", None, "not a mapping"),
])
def test_broken_lot_yaml_is_a_lot_error_naming_the_line(tmp_path, edit, needle, message):
    from accelcal.archive import lot_reader, yaml_reader

    text = edit(good_lot_text())
    d = tmp_path / "LU-1"
    d.mkdir()
    (d / "lot.yaml").write_text(text)
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(d)
    rs = e.value.reasons
    hit = [r for r in rs if message in r["message"]]
    assert hit, rs
    assert all(r["file"] == "lot.yaml" for r in rs)
    if needle is not None:
        assert hit[0]["line"] == yaml_line(text, needle), (hit, text)


def test_bad_entry_of_one_serial_rejects_that_serial_only(tmp_path):
    from accelcal.archive import lot_reader

    text = good_lot_text().replace("sense_resistor_ohm: 1000.00", "sense_resistor_ohm: -5")
    d = tmp_path / "LU-1"
    d.mkdir()
    (d / "lot.yaml").write_text(text)
    meta = lot_reader.load_lot(d)                      # the lot itself is fine
    bad, _ = lot_reader.serial_checks(meta, d)
    (r,) = bad["AL15-00001"]
    assert r["line"] == yaml_line(text, "sense_resistor_ohm: -5")
    assert "serials/0/sense_resistor_ohm: -5 is less than the minimum of 1" in r["message"]


def test_non_utf8_lot_yaml(tmp_path):
    from accelcal.archive import lot_reader, yaml_reader

    d = tmp_path / "LU-1"
    d.mkdir()
    (d / "lot.yaml").write_bytes(good_lot_text().encode().replace(b"I. Petrenko", b"I. P\xe9tr"))
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(d)
    assert "not UTF-8" in e.value.reasons[0]["message"]
    assert e.value.reasons[0]["line"] == yaml_line(good_lot_text(), "operator")


def test_good_lot_yaml_loads_and_dates_are_iso(tmp_path):
    from accelcal.archive import lot_reader

    d = tmp_path / "LU-1"
    d.mkdir()
    (d / "lot.yaml").write_text(good_lot_text())
    meta = lot_reader.load_lot(d)
    assert meta["test_date"] == "2026-12-01"
    assert meta["stand"]["equipment"][0]["calibration_due"] == "2027-03-01"


def test_programme_requires_setpoints_spanning_the_operating_range():
    from accelcal.science import tumble_runs

    cfg = {"programme": {"setpoints_C": [20], "operating_range_C": [-40, 80]}}
    assert tumble_runs.required_setpoints(cfg, 20.0) == [-40, 20, 80]
    cfg = {"programme": {"setpoints_C": [-40, 80], "operating_range_C": [-40, 80]}}
    assert tumble_runs.required_setpoints(cfg, 25.0) == [-40, 25, 80]
