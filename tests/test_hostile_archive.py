"""Issue 13: a hostile or broken archive never hangs the batch, lowers an uncertainty or
reads outside the archive.

One Snakemake run (conftest.damaged_run, shared with tests/test_bad_input.py, whose lots
are in the same archive) on an archive of distinct simulated serials, one damage per
serial (lot LH-1) or per lot (the other lots LH-*).  Expected outcomes are
written down here from the damage made (lines found in the file the test changed):

* the damaged serial or lot is in rejected.json with a reason naming the file (and
  line), every other serial and lot is certified;
* the run finishes within its timeout (a FIFO or a link to /dev/zero used to hang it);
* the archive is unchanged (every entry, of every kind, compared before and after);
* no byte of a file outside the archive that a link points to appears in any output.
"""
import csv
import hashlib
import json
import os
import re
import shutil
import socket
import stat
import subprocess
import tempfile
import time
import tracemalloc
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from _contracts import assert_reasons, spec_schema
from _shared import snakemake_cmd, suite_config

from accelcal import simulate
from accelcal.archive import layout, lot_reader, safe_fs, safe_text, yaml_reader
from accelcal.ingest import csv_tables, folder_rules, robust_stats, stand_files
from accelcal.science import stability
from accelcal.uncertainty import random_components as rcomp

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": True}
LOT = "LH-1"
MARKER = "OUTSIDE-THE-ARCHIVE-7f3a9c"       # in every file outside the archive
RUN_TIMEOUT_S = 600


# --- editing helpers (independent of accelcal.ingest) -------------------------------------

def lines_of(p):
    return Path(p).read_text().split("\n")


def first_data_line(p):
    """1-based line of the first data row (after comments and the header)."""
    ls = lines_of(p)
    return next(i for i, s in enumerate(ls) if not s.startswith("#")) + 2


def cyc(d, mount="OA", sp="+20", c=1):
    return Path(d) / "tumble" / mount / f"T{sp}" / f"cycle{c}.csv"


def launch(d, n):
    return Path(d) / "stability" / f"launch{n}.csv"


def replace_file(p, make):
    p = Path(p)
    p.unlink()
    make(p)


def tree_state(root):
    """Every entry under root, of every kind, without following links or opening FIFOs:
    {relative name: (kind, content sha256 | link text | None)}."""
    out = {}
    stack = [Path(root)]
    while stack:                            # iterative: os.walk recurses (the deep nest)
        d = stack.pop()
        for name in sorted(os.listdir(d)):
            p = d / name
            st = os.lstat(p)
            if stat.S_ISDIR(st.st_mode):
                stack.append(p)
            rel = p.relative_to(root).as_posix()
            if stat.S_ISREG(st.st_mode):
                if st.st_size > 1 << 24:        # the sparse files: size and blocks suffice
                    out[rel] = ("big", st.st_size, st.st_blocks)
                else:
                    out[rel] = ("file", hashlib.sha256(p.read_bytes()).hexdigest())
            elif stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(p))
            else:
                out[rel] = (stat.S_IFMT(st.st_mode), st.st_mtime_ns)
    return out


# --- the cases of lot LH-1: each returns [(file, line, substring)] or "accepted" --------------

def c_good(d, s):
    return "accepted"


def c_fifo(d, s):
    replace_file(cyc(d), os.mkfifo)
    return [(f"{s}/tumble/OA/T+20/cycle1.csv", None, "cycle1.csv is a FIFO (named pipe), not "
             "a regular file; not read")]


def c_socket(d, s):
    def make(p):                       # bound by its relative name: AF_UNIX paths are short
        here = os.getcwd()
        os.chdir(p.parent)
        try:
            sock = socket.socket(socket.AF_UNIX)
            sock.bind(p.name)
            sock.close()
        finally:
            os.chdir(here)
    replace_file(cyc(d, "OA", "-40", 2), make)
    return [(f"{s}/tumble/OA/T-40/cycle2.csv", None, "is a socket, not a regular file")]


def c_device(d, s):
    # a character device node inside the archive (as /dev/zero: major 1, minor 5)
    replace_file(cyc(d, "OA", "+80", 3), lambda p: os.mknod(p, 0o644 | stat.S_IFCHR,
                                                             os.makedev(1, 5)))
    return [(f"{s}/tumble/OA/T+80/cycle3.csv", None, "is a character device, not a regular "
             "file")]


def c_link_dev_zero(d, s):
    replace_file(launch(d, 2), lambda p: os.symlink("/dev/zero", p))
    return [(f"{s}/stability/launch2.csv", None, "is a symbolic link; links are not followed")]


def c_dangling(d, s):
    replace_file(cyc(d, "PA", "+20", 1), lambda p: os.symlink("/nonexistent/cycle1.csv", p))
    return [(f"{s}/tumble/PA/T+20/cycle1.csv", None, "is a symbolic link")]


def c_dir_as_csv(d, s):
    replace_file(cyc(d, "OA", "+20", 2), os.mkdir)
    return [(f"{s}/tumble/OA/T+20/cycle2.csv", None, "cycle2.csv is a folder, not a regular "
             "file")]


def c_fifo_launch(d, s):
    replace_file(launch(d, 1), os.mkfifo)
    return [(f"{s}/stability/launch1.csv", None, "is a FIFO (named pipe)")]


def c_link_out_csv(d, s, outside):
    target = outside / "cycle1.csv"
    replace_file(cyc(d), lambda p: os.symlink(target, p))
    return [(f"{s}/tumble/OA/T+20/cycle1.csv", None, "is a symbolic link")]


def c_huge(d, s):
    # a sparse file above the size limit: refused by its size, never read
    p = cyc(d, "PA", "-40", 1)
    with open(p, "r+b") as f:
        f.truncate(safe_fs.MAX_FILE_BYTES + (1 << 20))
    return [(f"{s}/tumble/PA/T-40/cycle1.csv", None, "larger than any stand file can be "
             f"({safe_fs.MAX_FILE_BYTES >> 20} MiB limit); not read")]


def _edit_rows(p, fn):
    ls = lines_of(p)
    k = first_data_line(p) - 1
    for i in range(k, len(ls)):
        if ls[i]:
            ls[i] = ",".join(fn(i + 1, ls[i].split(",")))
    Path(p).write_text("\n".join(ls))


def c_time_gap(d, s):
    # the last reading of the long launch 10^9 s after the others (a wrong clock)
    p = launch(d, 3)
    last = len([x for x in lines_of(p) if x])

    def fn(ln, f):
        if ln == last:
            f[0] = f"{float(f[0]) + 1e9:.1f}"
        return f
    _edit_rows(p, fn)
    return [(f"{s}/stability/launch3.csv", None, "days limit")]


def c_irregular(d, s):
    p = launch(d, 2)
    first = first_data_line(p)

    def fn(ln, f):
        if ln == first + 10:
            f[0] = f"{float(f[0]) + 0.5:.1f}"
        return f
    _edit_rows(p, fn)
    return [(f"{s}/stability/launch2.csv", None, "not on a regular time grid")]


def c_far_from_T0(d, s):
    _edit_rows(launch(d, 2), lambda ln, f: f[:2] + [f"{float(f[2]) + 10.0:.3f}"])
    return [(f"{s}/stability/launch2.csv", None, "from the reference temperature 20 degC "
             "(limit 3 degC)")]


def c_setpoint_leading_zero(d, s):
    os.rename(d / "tumble/OA/T+20", d / "tumble/OA/T+020")
    return [(f"{s}/tumble/OA/T+020", None, "'T+020' is not a setpoint folder name as the "
             "archive format writes them"), (f"{s}/tumble/OA/T+20", None, "missing run")]


def c_setpoint_fullwidth(d, s):
    os.rename(d / "tumble/OA/T-40", d / "tumble/OA/T-\uff14\uff10")
    return [(f"{s}/tumble/OA/T-\uff14\uff10", None, "its digits are not ASCII digits; not "
             "guessed"), (f"{s}/tumble/OA/T-40", None, "missing run")]


def c_setpoint_no_sign(d, s):
    os.rename(d / "tumble/PA/T+80", d / "tumble/PA/T80")
    return [(f"{s}/tumble/PA/T80", None, "it has no sign"),
            (f"{s}/tumble/PA/T+80", None, "missing run")]


def c_bidi_stroke(d, s):
    p = cyc(d, "OA", "-40", 1)
    ln = first_data_line(p) + 3
    _edit_rows(p, lambda i, f: f[:2] + ["F\u202eS"] + f[3:] if i == ln else f)
    return [(f"{s}/tumble/OA/T-40/cycle1.csv", ln, "stroke 'F\\u202eS' is not FS or BS")]


def c_undecodable_name(d, s):
    # a file whose name is not UTF-8: shown escaped, the summary must not crash on it
    os.close(os.open(os.fsencode(cyc(d).parent) + b"/cycle\xff.csv", os.O_CREAT | os.O_WRONLY))
    return [(f"{s}/tumble/OA/T+20/cycle\\udcff.csv", None, "unexpected regular file "
             "'cycle\\udcff.csv'")]


def c_latin1(d, s):
    p = cyc(d, "OA", "+80", 1)
    ln = first_data_line(p) + 20
    b = p.read_bytes().split(b"\n")
    b[ln - 1] = b[ln - 1] + b"\xb0"               # a degree sign in Latin-1
    p.write_bytes(b"\n".join(b))
    return [(f"{s}/tumble/OA/T+80/cycle1.csv", ln, f"line {ln} is not UTF-8 text: byte 0xB0")]


def c_cr_only(d, s):
    p = cyc(d, "PA", "-40", 2)
    p.write_bytes(p.read_bytes().replace(b"\n", b"\r"))
    return [(f"{s}/tumble/PA/T-40/cycle2.csv", 1, "lines end with CR only (old Mac format)")]


def c_trailing_comma(d, s):
    p = cyc(d, "PA", "+80", 2)
    ls = lines_of(p)
    h = first_data_line(p) - 2
    ls[h] += ","
    p.write_text("\n".join(ls))
    return [(f"{s}/tumble/PA/T+80/cycle2.csv", h + 1, "ends with a comma (an empty column name "
             "after temp_C)")]


def c_upper_csv(d, s):
    os.rename(cyc(d, "OA", "+20", 3), cyc(d, "OA", "+20", 3).with_name("cycle3.CSV"))
    return [(f"{s}/tumble/OA/T+20/cycle3.CSV", None, "file names are case-sensitive (expected "
             "'cycle3.csv')"), (f"{s}/tumble/OA/T+20", None, "has 2 cycle files, 3 required")]


def c_trailing_empty(d, s):
    p = cyc(d, "OA", "-40", 3)
    n = len(lines_of(p))                        # the last element is "" after the final \n
    p.write_text(p.read_text() + "\n\n")
    return [(f"{s}/tumble/OA/T-40/cycle3.csv", n, f"2 empty lines at the end of the file (from "
             f"line {n})")]


def nest(d, levels, leaf=None):
    """``levels`` nested folders 'd' under d (relative mkdirs), a file ``leaf`` at the bottom."""
    fd = os.open(d, os.O_RDONLY)
    try:
        for _ in range(levels):
            os.mkdir("d", dir_fd=fd)
            nfd = os.open("d", os.O_RDONLY, dir_fd=fd)
            os.close(fd)
            fd = nfd
        if leaf:
            os.close(os.open(leaf, os.O_CREAT | os.O_WRONLY, dir_fd=fd))
    finally:
        os.close(fd)


def c_deep_nest(d, s):
    # 1,200 nested folders in thermal/: deeper than Python's recursion limit (os.walk)
    nest(d / "thermal", 1200, "x.csv")
    return [(f"{s}/thermal/d", None, "unexpected folder 'd' in thermal/ (only ramp.csv "
             "belongs there)")]


def c_output_name(d, s):
    return [("lot.yaml", "LINE", "is the name of an output file of the pipeline")]


CASES = {
    "AL15-GOOD1": c_good, "AL15-GOOD2": c_good,
    "AL15-FIFO": c_fifo, "AL15-SOCKET": c_socket, "AL15-DEVICE": c_device,
    "AL15-DEVZERO": c_link_dev_zero, "AL15-DANGLING": c_dangling, "AL15-DIRCSV": c_dir_as_csv,
    "AL15-FIFOLAUNCH": c_fifo_launch, "AL15-LINKOUT": c_link_out_csv, "AL15-HUGE": c_huge,
    "AL15-TIMEGAP": c_time_gap, "AL15-IRREGULAR": c_irregular, "AL15-FAR-T0": c_far_from_T0,
    "AL15-T020": c_setpoint_leading_zero, "AL15-FULLWIDTH": c_setpoint_fullwidth,
    "AL15-NOSIGN": c_setpoint_no_sign, "AL15-BIDI": c_bidi_stroke,
    "AL15-BADNAME": c_undecodable_name, "AL15-LATIN1": c_latin1, "AL15-CRONLY": c_cr_only,
    "AL15-TRAILCOMMA": c_trailing_comma, "AL15-UPPERCSV": c_upper_csv,
    "AL15-TRAILEMPTY": c_trailing_empty, "AL15-DEEP": c_deep_nest,
    "rejected.json": c_output_name, "lot-summary.csv": c_output_name,
    "register.sqlite": c_output_name,
    # lot.yaml entry cases (their folders are good data)
    "AL15-NANR": c_good, "AL15-OCTR": c_good, "0123": c_good,
    # two serials with byte-identical data (a copy error on the stand)
    "AL15-COPYA": c_good, "AL15-COPYB": c_good,
}
LONG = "AL15-" + "X" * 295                     # 300 characters: no folder can have it
HUGE_NAME = "S" * 3000                         # shown cut: 1000 characters and the length
HUGE_SHOWN = "S" * 1000 + "... (3000 characters)"
BIDI_NAME = "AL15-\u202e1"                     # shown escaped
BIDI_SHOWN = "AL15-\\u202e1"
ENTRY_EDITS = {                                # serial -> (lot.yaml entry text, expected)
    "AL15-NANR": ("{serial: AL15-NANR, sense_resistor_ohm: .nan}",
                  f"serials/{list(CASES).index('AL15-NANR')}/sense_resistor_ohm: .nan is not a "
                  "number (NaN)"),
    "AL15-OCTR": ("{serial: AL15-OCTR, sense_resistor_ohm: 01000}",
                  f"serials/{list(CASES).index('AL15-OCTR')}/sense_resistor_ohm: written as "
                  "01000, which YAML reads as the "
                  "octal number 512"),
    "0123": ("{serial: 0123, sense_resistor_ohm: R}",
             "serial 0123 is written without quotes, so YAML reads it as the octal number 83"),
}
GOOD_LOT = "LH-GOOD"
#: text of the good lot's lot.yaml that is markup in XML: the DCC must carry it as text
XML_TEXT = {"operator": 'I. P </dcc:content><x a="1">&amp;</x> "q" \'a\' ]]>',
            "model": "OIH-5E <!-- c --> &lt; <?pi x?>", "id": "STAND-2 <![CDATA[ x ]]>"}


def xml_hostile(text):
    """The good lot.yaml with :data:`XML_TEXT` as its operator, first model and stand id."""
    return (text.replace("operator: I. Petrenko", f"operator: {json.dumps(XML_TEXT['operator'])}")
            .replace("model: OIH-5E", f"model: {json.dumps(XML_TEXT['model'])}")
            .replace("  id: STAND-2", f"  id: {json.dumps(XML_TEXT['id'])}"))


def lot_text(lot, entries):
    return simulate.lot_yaml_text(lot, entries, {**simulate.DEFAULT_STAND, **FAST_STAND})


BAD_LOTS = {   # lot -> (edit of a good lot.yaml, needle of the expected line, message)
    "LH-NAN": (lambda t: t.replace("g_local_m_s2: 9.8106", "g_local_m_s2: .nan"),
               "g_local_m_s2", "stand/g_local_m_s2: .nan is not a number (NaN)"),
    "LH-INF": (lambda t: t.replace("temperature_C: 0.1", "temperature_C: .inf"),
               "temperature_C: .inf", "stand/uncertainty/temperature_C: .inf is infinite"),
    "LH-MINF": (lambda t: t.replace("reference_temperature_C: 20", "reference_temperature_C: "
                                    "-.inf"), "reference_temperature_C",
                "reference_temperature_C: -.inf is infinite"),
    "LH-ABSURD": (lambda t: t.replace("voltmeter_range_V: 10", "voltmeter_range_V: 1.0e+300"),
                  "voltmeter_range_V", "voltmeter_range_V: 1e+300 is greater than the maximum"),
    "LH-FV": (lambda t: t.replace("format_version: 1", "format_version: 1.0"), "format_version",
              "format_version: 1.0 is a decimal number"),
    "LH-BIDI": (lambda t: t.replace("operator: I. Petrenko", 'operator: "I. Pe\\u202Etrenko"'),
                "operator", "operator: contains U+202E RIGHT-TO-LEFT OVERRIDE at character 6"),
    "LH-SURROGATE": (lambda t: t.replace("product: AL-15", 'product: AL-15\ncustomer: '
                                         '"Navi\\uD800gator"'), "customer",
                     "customer: contains U+D800 at character 5"),
    "LH-CONTROL": (lambda t: t.replace("  id: STAND-2", '  id: "STAND-2\\x07"'), "id: ",
                   "stand/id: contains U+0007"),
    "LH-LONGTEXT": (lambda t: t.replace("operator: I. Petrenko", "operator: " + "P" * 3000),
                    "operator", "operator: text of 3000 characters, at most 200"),
}


@pytest.fixture(scope="module")
def run(damaged_run):
    """This module's view of the session's run on damaged input (conftest.damaged_run,
    outside pytest's numbered temporary folders: the 1,200-deep nest): its archive also
    holds the lots of tests/test_bad_input.py (``other_lots``)."""
    return {**damaged_run["hostile"], "arch": damaged_run["arch"], "res": damaged_run["res"],
            "before": damaged_run["before"], "elapsed": damaged_run["elapsed"],
            "other_lots": damaged_run["bad"]["lots"]}


def build_lots(base, arch):
    """Write this module's lots into ``arch`` (scratch files and the outside of the archive
    under ``base``); returns the expected outcomes, lot.yaml of LH-1 and ``lots`` (the
    folders made in ``arch``)."""
    scratch, outside = base / "scratch", base / "outside"
    arch.mkdir(parents=True, exist_ok=True)
    existing = set(os.listdir(arch))
    names = list(CASES)
    # distinct simulated serials (copies of one would all be "identical data")
    truths = simulate.write_lot(scratch, "BASE", n_serials=len(names) + 1, seed=1313,
                                stand=FAST_STAND, serial_prefix="SIM-")
    sims = sorted(truths)
    R = {s: truths[s]["sense_resistor_ohm"] for s in sims}
    lot_dir = arch / LOT
    lot_dir.mkdir(parents=True)
    outside.mkdir(parents=True)
    # outside the archive: a lot, a serial and a CSV, every file carrying the marker
    out_serial = outside / "SERIAL"
    shutil.copytree(scratch / "BASE" / sims[-1], out_serial)
    for p in out_serial.rglob("*.csv"):
        p.write_text(f"# {MARKER}\n" + p.read_text())
    shutil.copy(out_serial / "tumble/OA/T+20/cycle1.csv", outside / "cycle1.csv")
    (outside / "lot.yaml").write_text(lot_text("LH-LINK", [("AL15-GOOD1", 1000.0)]).replace(
        "operator: I. Petrenko", f"operator: {MARKER}"))
    expected, entries = {}, []
    for name, sim in zip(names, sims):
        d = lot_dir / name
        shutil.copytree(scratch / "BASE" / sim, d)
        fn = CASES[name]
        expected[name] = fn(d, name, outside) if fn is c_link_out_csv else fn(d, name)
        entries.append((name, R[sim]))
    shutil.rmtree(lot_dir / "AL15-COPYB")
    shutil.copytree(lot_dir / "AL15-COPYA", lot_dir / "AL15-COPYB")
    os.symlink(out_serial, lot_dir / "AL15-LINKSERIAL")          # a serial folder leaving it
    entries += [("AL15-LINKSERIAL", 1000.0), (LONG, 1000.0), (HUGE_NAME, 1000.0),
                (BIDI_NAME, 1000.0)]
    expected["AL15-LINKSERIAL"] = [("AL15-LINKSERIAL", None, "the data folder AL15-LINKSERIAL/ "
                                    "is a symbolic link; links are not followed")]
    expected[LONG] = [("lot.yaml", "LINE", "serial name of 300 characters")]
    expected[HUGE_SHOWN] = [("lot.yaml", "LINE", "serial name of 3000 characters")]
    expected[BIDI_SHOWN] = [("lot.yaml", "LINE", f"serial name '{BIDI_SHOWN}' contains U+202E "
                             "RIGHT-TO-LEFT OVERRIDE")]
    text = lot_text(LOT, entries).replace(BIDI_NAME, '"AL15-\\u202E1"')
    line_of = {HUGE_SHOWN: text.split("\n").index(f"  - {{serial: {HUGE_NAME}, "
                                                   "sense_resistor_ohm: 1000.00}") + 1,
               BIDI_SHOWN: next(i for i, x in enumerate(text.split("\n"), 1)
                                if "u202E1" in x)}
    for name, (entry, _) in ENTRY_EDITS.items():
        old = next(x for x in text.split("\n") if x.startswith(f"  - {{serial: {name},"))
        text = text.replace(old, "  - " + entry.replace("R}", f"{R[sims[names.index(name)]]}}}"))
    (lot_dir / "lot.yaml").write_text(text)
    for i, x in enumerate(text.split("\n"), 1):
        if x.startswith("  - {serial: "):
            line_of.setdefault(x[len("  - {serial: "):].split(",")[0], i)
    for name, (_, msg) in ENTRY_EDITS.items():
        expected[name] = [("lot.yaml", line_of[name], msg)]
    for name in list(expected):
        expected[name] = expected[name] if expected[name] == "accepted" else [
            (f, line_of[name] if ln == "LINE" else ln, m) for f, ln, m in expected[name]]

    # other lots: a good one, lot.yaml damaged in each way, lot.yaml that is no file
    good = lot_text("X", [("AL15-00001", R[sims[-1]])])
    for lot, (edit, _, _) in {GOOD_LOT: (xml_hostile, 0, 0), **BAD_LOTS}.items():
        (arch / lot).mkdir()
        (arch / lot / "lot.yaml").write_text(edit(good.replace("lot: X", f"lot: {lot}")))
        shutil.copytree(scratch / "BASE" / sims[-1], arch / lot / "AL15-00001")
    for lot in ("LH-FIFO", "LH-LINK", "LH-BIG"):
        (arch / lot).mkdir()
    os.mkfifo(arch / "LH-FIFO" / "lot.yaml")
    os.symlink(outside / "lot.yaml", arch / "LH-LINK" / "lot.yaml")
    with open(arch / "LH-BIG" / "lot.yaml", "wb") as f:      # tens of MB, sparse: never parsed
        f.write(good.replace("lot: X", "lot: LH-BIG").encode())
        f.truncate(40 << 20)
    os.symlink(outside, arch / "LH-LINKLOT")                 # a lot folder leaving the archive
    (outside / "LOTCOPY").mkdir()
    # hidden folders are not lots (a file-server snapshot of a lot)
    (arch / ".snapshot").mkdir()
    shutil.copytree(arch / GOOD_LOT, arch / ".snapshot" / GOOD_LOT)
    shutil.copy(arch / GOOD_LOT / "lot.yaml", arch / ".snapshot" / "lot.yaml")

    return {"base": base, "expected": expected, "lot_yaml": text,
            "lots": sorted(set(os.listdir(arch)) - existing - {".snapshot"})}


def rejected(run, lot=LOT):
    rej = json.loads((run["res"] / lot / "rejected.json").read_text())
    jsonschema.validate(rej, spec_schema("rejected.schema.json"))
    return {r["serial"]: r["reasons"] for r in rej}


def rejected_cases():
    return sorted(n for n, f in CASES.items() if f is not c_good) + sorted(ENTRY_EDITS) + [
        "AL15-LINKSERIAL", LONG, HUGE_SHOWN, BIDI_SHOWN]


# --- per category ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", rejected_cases(), ids=lambda n: n[:20])
def test_damaged_serial_is_refused_with_the_reason_naming_file_and_line(run, name):
    rej = rejected(run)
    assert name in rej, f"{name} not rejected"
    got = rej[name]
    assert_reasons(got, run["expected"][name])   # the damaged file or run, nothing else
    assert not any("internal error" in r["message"] for r in got)
    assert not (run["res"] / LOT / name / "results.json").exists() if layout.SERIAL_RE.match(
        name) else True


def test_every_other_serial_is_certified(run):
    rows = list(csv.DictReader(open(run["res"] / LOT / "lot-summary.csv", encoding="utf-8")))
    acc = {r["serial"] for r in rows if r["status"] == "accepted"}
    assert acc == {n for n, e in run["expected"].items() if e == "accepted"}
    for n in acc:
        assert (run["res"] / LOT / n / "certificate.pdf").is_file()
    # every serial of lot.yaml is in the summary once (the 300-character one included)
    assert sorted(r["serial"] for r in rows) == sorted(run["expected"])


def test_run_time_is_bounded(run):
    # a FIFO, a socket, a device or a link to /dev/zero used to hang the chunk forever
    assert run["elapsed"] < RUN_TIMEOUT_S


def test_archive_unchanged(run):
    assert tree_state(run["arch"]) == run["before"]


def test_no_byte_from_outside_the_archive_in_any_output(run):
    for p in run["res"].rglob("*"):
        if p.is_file():
            assert MARKER.encode() not in p.read_bytes(), p
    # the lot whose lot.yaml links outside and the linked lot folder are refused as such
    for lot, text in (("LH-LINK", "lot.yaml is a symbolic link; links are not followed"),
                      ("LH-LINKLOT", "the lot folder is a symbolic link")):
        (r,) = rejected(run, lot)["(whole lot)"]
        assert text in r["message"], r


@pytest.mark.parametrize("lot", sorted(BAD_LOTS))
def test_bad_lot_yaml_value_refuses_the_lot_naming_field_and_line(run, lot):
    _, needle, msg = BAD_LOTS[lot]
    rej = rejected(run, lot)
    assert list(rej) == ["(whole lot)"]
    text = (run["arch"] / lot / "lot.yaml").read_text()
    line = next(i for i, s in enumerate(text.split("\n"), 1) if needle in s)
    assert any(r["file"] == "lot.yaml" and r["line"] == line and msg in r["message"]
               for r in rej["(whole lot)"]), rej
    assert not any("internal error" in r["message"] for r in rej["(whole lot)"])
    assert not list((run["res"] / lot).rglob("results.json"))   # no U, let alone a smaller one
    # the summary is written, readable UTF-8, and shows unsafe text escaped
    html = (run["res"] / lot / "lot-summary.html").read_bytes().decode("utf-8")
    assert "\u202e" not in html and "\x07" not in html


def test_lot_yaml_not_a_regular_file_or_too_big_is_refused_unread(run):
    for lot, text in (("LH-FIFO", "lot.yaml is a FIFO (named pipe), not a regular file"),
                      ("LH-BIG", "lot.yaml is 40 MiB, larger than a lot.yaml can be (1.0 MiB "
                                 "limit); not read")):
        (r,) = rejected(run, lot)["(whole lot)"]
        assert r["file"] == "lot.yaml" and text in r["message"], r


def test_good_lot_next_to_the_bad_ones_is_certified(run):
    assert rejected(run, GOOD_LOT) == {}
    assert (run["res"] / GOOD_LOT / "AL15-00001" / "certificate.pdf").is_file()


def test_markup_in_lot_yaml_is_text_in_the_dcc(run):
    from lxml import etree

    from accelcal.issuance import cert_pdf

    d = run["res"] / GOOD_LOT / "AL15-00001"
    xml = (d / "certificate.dcc.xml").read_bytes()
    assert cert_pdf.pdf_attachments(d / "certificate.pdf")["certificate.dcc.xml"] == (
        xml, "Alternative")
    root = etree.fromstring(xml)
    texts = [e.text or "" for e in root.iter()]
    assert XML_TEXT["operator"] in texts and XML_TEXT["model"] in texts
    assert f"test stand {XML_TEXT['id']}" in texts
    # nothing of it became markup: no element, comment, PI or CDATA section of its own
    assert {etree.QName(e).namespace for e in root.iter() if isinstance(e.tag, str)} <= {
        "https://ptb.de/dcc", "https://ptb.de/si"}
    assert not [e for e in root.iter() if not isinstance(e.tag, str)]
    assert b"<![CDATA[" not in xml and b"<?pi" not in xml and b"<!--" not in xml


def test_hidden_folder_is_not_a_lot(run):
    assert not (run["res"] / ".snapshot").exists()
    lots = sorted(p.name for p in run["res"].iterdir() if p.is_dir() and p.name != ".accelcal"
                  and p.name not in run["other_lots"])
    assert lots == sorted([LOT, GOOD_LOT, "LH-FIFO", "LH-LINK", "LH-BIG", "LH-LINKLOT",
                           *BAD_LOTS])


def test_serial_named_like_an_output_never_touched_the_outputs(run):
    lot_out = run["res"] / LOT
    assert json.loads((lot_out / "rejected.json").read_text())       # still the lot's list
    assert (lot_out / "lot-summary.csv").read_text().startswith("serial,status")
    assert not (lot_out / "register.sqlite").exists()


def test_identical_data_is_flagged_on_both_serials(run):
    for s, other in (("AL15-COPYA", "AL15-COPYB"), ("AL15-COPYB", "AL15-COPYA")):
        r = json.loads((run["res"] / LOT / s / "results.json").read_text())
        jsonschema.validate(r, spec_schema("results.schema.json"))
        flags = [f for f in r["quality_flags"] if f["code"] == "identical_data"]
        assert len(flags) == 1, r["quality_flags"]
        (f,) = flags
        n_files = sum(1 for p in (run["arch"] / LOT / s).rglob("*.csv"))
        assert f["file"].startswith(f"{s}/") and f["line"] is None
        assert f"{n_files} data files of {s} are byte-identical to files of serial {other}" \
            in f["message"]
    for s in ("AL15-GOOD1", "AL15-GOOD2"):
        r = json.loads((run["res"] / LOT / s / "results.json").read_text())
        assert not [f for f in r["quality_flags"] if f["code"] == "identical_data"]
    # and the certificate says it in words
    from accelcal.issuance import cert_pdf
    text = " ".join(cert_pdf.pdf_page_texts(
        (run["res"] / LOT / "AL15-COPYB" / "certificate.pdf").read_bytes()))
    assert "byte-identical to files of serial" in " ".join(text.split())


def test_summary_shows_unsafe_text_escaped(run):
    html = (run["res"] / LOT / "lot-summary.html").read_bytes().decode("utf-8")
    assert "\u202e" not in html and "F\\u202eS" in html
    assert "cycle\\udcff.csv" in html


# --- unit level: no Snakemake ----------------------------------------------------------------

def numeric_fields(text):
    """(line index, key) of every plain number of a lot.yaml text."""
    out = []
    for i, x in enumerate(text.split("\n")):
        for part in x.replace("{", ",").replace("}", ",").split(","):
            if ":" in part:
                k, v = part.split(":", 1)
                try:
                    float(v)
                except ValueError:
                    continue
                if '"' not in v:
                    out.append((i, k.strip().lstrip("- ").strip(), v.strip()))
    return out


def refused_value(tmp_path, line_start, written):
    """The one reason of load_lot when the field on the line ``line_start`` (e.g.
    'level_arcsec: 2') is written as ``written``, and that field's line."""
    key = line_start.split(": ")[0]
    text = lot_text("LU-1", [("AL15-00001", 1000.0)]).replace(line_start, f"{key}: {written}")
    (tmp_path / "lot.yaml").write_text(text)
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(tmp_path)
    (r,) = e.value.reasons
    return r, next(i for i, s in enumerate(text.split("\n"), 1) if f"{key}: " in s)


@pytest.mark.parametrize("written, fix", [("2e-5", "2.0e-5"), ("1.0e300", "1.0e+300"),
                                          ("5e3", "5.0e+3")])
def test_number_yaml_reads_as_text_names_the_fix(tmp_path, written, fix):
    r, line = refused_value(tmp_path, "acceleration_setting_g: 2.0e-5", written)
    assert r["line"] == line
    assert f"YAML 1.1 reads {written} as text, not as a number" in r["message"]
    assert r["message"].endswith(f"; write {fix})")


@pytest.mark.parametrize("written, reads", [("0123", "octal number 83"),
                                            ("0x1F", "hexadecimal number 31"),
                                            ("0b101", "binary number 5"),
                                            ("1:30", "base-60 number 90"),
                                            ("1:30.5", "base-60 number 90.5")])
def test_numbers_yaml_reads_in_another_base_are_refused(tmp_path, written, reads):
    r, line = refused_value(tmp_path, "level_arcsec: 2", written)
    assert r["line"] == line
    assert r["message"] == (f"lot.yaml: stand/uncertainty/level_arcsec: written as {written}, "
                            f"which YAML reads as the {reads}; write the number in plain "
                            "decimal digits (or in quotes if it is text)")


def test_nan_in_any_number_of_lot_yaml_is_refused_never_used(tmp_path):
    text = lot_text("LU-1", [("AL15-00001", 1000.0)])
    fields = numeric_fields(text)
    assert {"g_local_m_s2", "sense_resistor_ohm", "voltmeter_range_V", "temperature_C",
            "reference_temperature_C", "format_version"} <= {k for _, k, _ in fields}
    for bad in (".nan", ".inf", "-.inf"):
        for i, key, value in fields:
            ls = text.split("\n")
            ls[i] = ls[i].replace(f"{key}: {value}", f"{key}: {bad}", 1)
            d = tmp_path / f"{i}-{key}{bad}"   # a key may be on two lines (issue 23)
            d.mkdir()
            (d / "lot.yaml").write_text("\n".join(ls))
            try:
                meta = lot_reader.load_lot(d)
            except yaml_reader.LotError as e:
                assert any(key in r["message"] and r["line"] == i + 1 for r in e.reasons), \
                    (key, e.reasons)
                continue
            # accepted as a lot only when the value belongs to one serial, which is refused
            bad_serials, _ = lot_reader.serial_checks(meta, d)
            assert key == "sense_resistor_ohm" and list(bad_serials) == ["AL15-00001"], key


def test_drift_uncertainty_memory_is_proportional_to_the_launch():
    # 10^6 readings (11.6 days at 1 Hz): 10,000 windows, whose n x n matrix would be 800 MB
    rng = np.random.default_rng(5)
    n = 1_000_000
    t = np.arange(n, dtype=float)
    b = 1e-3 + 3e-6 * t / 3600 + rng.normal(0, 1e-6, n)
    tracemalloc.start()
    d = rcomp.drift_slope_uncertainty(t, b, 100.0)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 12 * t.nbytes, f"peak {peak / 2**20:.0f} MiB"
    assert d["u_g_per_h"] > 0 and np.isfinite(d["u_g_per_h"])


def test_allan_of_a_long_launch_stays_proportional():
    # 2*10^5 readings (55 h at 1 Hz, 14x the 4 h launch of tests/test_stability.py); the
    # peak is 8x the data at 2*10^5 as at 5*10^5 (under tracemalloc, 1.7 s a 10^5 readings)
    rng = np.random.default_rng(6)
    n = 200_000
    t = np.arange(n, dtype=float)
    b = rng.normal(0, 1e-6, n)
    tracemalloc.start()
    a = stability.allan_deviation(t, b)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 40 * t.nbytes, f"peak {peak / 2**20:.0f} MiB"
    # white noise: sigma(tau) = sigma / sqrt(tau / dt) at the first octaves
    assert a["adev_g"][0] == pytest.approx(1e-6, rel=0.01)
    assert a["adev_g"][4] == pytest.approx(1e-6 / 4, rel=0.05)


def test_settle_matches_the_refit_per_start_and_is_linear():
    rng = np.random.default_rng(7)
    for trial in range(200):
        m = int(rng.integers(3, 60))
        t = np.cumsum(rng.uniform(0.5, 1.5, m))
        x = 1.0 + rng.normal(0, 1e-5, m) + 3e-4 * np.exp(-t / rng.uniform(1, 20))
        thr = float(rng.uniform(1e-6, 2e-4))
        k_min = int(rng.integers(2, 8))
        ref = next((k for k in range(0, max(m - k_min, 0) + 1)
                    if abs(robust_stats.block_trend(t[k:], x[k:])) <= thr), None)
        assert stand_files.settle(t, x, thr, k_min) == ref, trial
    # 2*10^5 readings that never settle: the search is one pass, not 10^5 refits
    t = np.arange(200_000, dtype=float)
    x = 1e-3 * t
    t0 = time.process_time()
    assert stand_files.settle(t, x, 1e-6, 5) is None
    assert time.process_time() - t0 < 5.0


def test_longest_allowed_names_wrap_on_the_certificate(tmp_path, monkeypatch):
    """A MAX_TEXT_CHARS operator and customer without a space: every line of them stays
    inside the page's content box (the cell wraps them)."""

    from accelcal.issuance import cert_render
    from accelcal.run import issue_job

    cfg = suite_config()
    cfg["register"] = {**cfg.get("register", {}), "enabled": False}
    who = "W" * safe_text.MAX_TEXT_CHARS
    cfg["dcc"]["customers"] = {who.replace("W", "C"): {"email": "c@x.example.org",
                                                       "city": "C", "country_code": "UA"}}
    html = []
    real = cert_render.html_to_pdf
    monkeypatch.setattr(cert_render, "html_to_pdf", lambda h, *a, **k: (html.append(h), real(
        h, *a, **k))[1])
    who = "W" * safe_text.MAX_TEXT_CHARS
    arch = tmp_path / "archive"
    truths = simulate.write_lot(arch, "LW-1", n_serials=1, seed=9, stand=FAST_STAND)
    p = arch / "LW-1" / "lot.yaml"
    p.write_text(p.read_text().replace("operator: I. Petrenko", f"operator: {who}\n"
                                       f"customer: {who.replace('W', 'C')}"))
    issue_job.run_chunk(arch / "LW-1", tmp_path / "res", list(truths), cfg, tmp_path / "st.json")
    (s,) = truths
    assert (tmp_path / "res" / s / "certificate.pdf").is_file() and len(html) == 1
    wp, css, fonts = cert_render._weasy()
    doc = wp.HTML(string=html[0], base_url=cert_render.TEMPLATES.as_uri() + "/",
                  url_fetcher=cert_render._fetcher()).render(stylesheets=[css],
                                                             font_config=fonts)
    seen = {"W": 0, "C": 0}
    for page in doc.pages:
        pb = page._page_box
        x1 = pb.content_box_x() + pb.width + 0.5
        for box in pb.descendants():
            if type(box).__name__ != "LineBox":
                continue
            text = "".join(getattr(t, "text", "") for t in box.descendants())
            for ch in seen:
                runs = re.findall(f"{ch}{{10,}}", text)
                if runs:
                    seen[ch] += sum(map(len, runs))
                    assert box.position_x + box.width <= x1, (text[:40], box.width)
    assert seen == {"W": safe_text.MAX_TEXT_CHARS, "C": safe_text.MAX_TEXT_CHARS}


def test_folder_named_like_the_register_is_a_lot(tmp_path):
    """The register is in <results>/.accelcal/: a lot folder of that name collides with nothing
    (processed end to end through Snakemake in test_issuance)."""
    for name in ("register.sqlite", "L1"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "lot.yaml").write_text(lot_text(name, [("AL15-00001", 1000.0)]))
    assert [p.name for p in lot_reader.discover_lots(tmp_path)] == ["L1", "register.sqlite"]


# a Snakemake run of its own: make test-slow; the fast suite runs a lot folder named
# 'Lot [7] {x} é' (spaces, brackets, braces, non-ASCII) in test_issuance.py's odd_archive
@pytest.mark.slow
def test_lot_folder_with_spaces_and_brackets_is_processed(tmp_path):
    arch = tmp_path / "archive"
    simulate.write_lot(arch, "LS-1", n_serials=1, seed=21, stand=FAST_STAND)
    simulate.write_lot(arch, "LS-2", n_serials=1, seed=22, stand=FAST_STAND)
    os.rename(arch / "LS-2", arch / "LS 2 [b]")
    res = tmp_path / "results"
    p = subprocess.run(snakemake_cmd(arch, res), cwd=ROOT, capture_output=True,
                       text=True, timeout=RUN_TIMEOUT_S)
    assert p.returncode == 0, p.stderr[-3000:]
    for lot in ("LS-1", "LS 2 [b]"):
        assert json.loads((res / lot / "rejected.json").read_text()) == []
        assert len(list((res / lot).glob("*/certificate.pdf"))) == 1


def test_deep_folder_nest_neither_recurses_nor_hangs():
    # 1,500 nested folders under a serial: the stamp's walk is iterative and bounded
    top = Path(tempfile.mkdtemp(prefix="accelcal-deep-"))     # see the fixture: not tmp_path
    d = top / "L" / "AL15-1" / "thermal"
    d.mkdir(parents=True)
    try:
        nest(d, 1500, "x.csv")
        files = safe_fs.serial_files(top / "L", "AL15-1")
        assert files == []                  # nothing within MAX_DEPTH levels is a file
        assert [k for _, k in safe_fs.walk_tree(top / "L" / "AL15-1")] == []
    finally:
        subprocess.run(["rm", "-rf", "--", str(top)], check=False)


def test_folder_of_many_stray_files_gives_a_bounded_rejection(tmp_path):
    d = tmp_path / "AL15-1" / "stability"
    d.mkdir(parents=True)
    for i in range(5000):
        (d / f"junk{i:05d}.txt").write_bytes(b"")
    files, reasons = folder_rules.run_files(safe_fs.list_dir(d), "AL15-1/stability",
                                      stand_files.LAUNCH_FILE, "launch<n>.csv")
    assert files == {}
    assert len(reasons) == csv_tables.MAX_REASONS_PER_FILE + 1
    assert reasons[-1] == {"file": "AL15-1/stability", "line": None, "message": "... and 4990 "
                           "more unexpected entries in this folder"}
    assert reasons[0]["message"] == ("unexpected regular file 'junk00000.txt' in stability "
                                     "(only launch<n>.csv files belong there)")
