"""Register of issued certificates: deterministic ids, revisions, supersession, verification."""
import hashlib
import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import _pgserver
import pytest
from _shared import suite_config

from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.issuance import cert_pdf, cert_render, register, register_db
from accelcal.run import batch_job, issue_job

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}


@pytest.fixture(params=["sqlite", "postgresql"])
def db_kind(request):
    """The register's engines: every test taking ``loc`` runs on both."""
    return request.param


@pytest.fixture
def new_loc(db_kind, tmp_path):
    """A factory of locations of new empty registers on the engine under test."""
    n = iter(range(100))
    return lambda: (tmp_path / f"reg{next(n)}.sqlite" if db_kind == "sqlite"
                    else _pgserver.fresh_url())


@pytest.fixture
def loc(new_loc):
    return new_loc()


def raw(loc, sql, params=()):
    """Run one statement on the register behind ``loc`` as its administrator would."""
    c = register_db.Connection(loc)
    try:
        c.tx(lambda: c.x(sql, params))
    finally:
        c.close()


def fake_results(lot="L1", serial="S1", k1=1.3, **ids):
    return {"format_version": 1, "lot": lot, "serial": serial, "product": "AL-15", **ids,
            "coefficients": {"K1": {"value": k1, "unit": "mA/g", "U": None, "k": None}},
            "provenance": {"inputs": [], "software_version": "t", "config_sha256": "c"}}


def revision_for(reg, lot, serial, content_sha):
    """The revision rule of batch_job.process_one: same statement -> the current revision,
    another one -> the next, superseding the current."""
    cur = reg.current(lot, serial)
    if cur is None:
        return 1, None
    if cur["content_sha256"] == content_sha and not cur["withdrawn_utc"]:
        return cur["revision"], cur["supersedes"]
    return cur["revision"] + 1, cur["certificate_id"]


def issue(reg, res, date="2026-12-01"):
    """What batch_job.process_one does with the register, with a tiny PDF."""
    csha = register.content_sha256(res)
    rev, sup = revision_for(reg, res["lot"], res["serial"], csha)
    cid = register.certificate_id(res["lot"], res["serial"], rev)
    res = {**res, "certificate_id": cid, "revision": rev, "supersedes": sup}
    rbytes = json.dumps(res).encode()
    pdf = cert_render.html_to_pdf(f"<html><body><p>{cid}</p></body></html>",
                                  attachments=[{"name": "results.json", "data": rbytes}],
                                  date=date)
    state = reg.record(res["lot"], res["serial"], rev, cid, csha,
                       hashlib.sha256(pdf).hexdigest(), date, sup, "t")
    return cid, pdf, state


def test_ids_are_deterministic_unique_and_parseable():
    a = register.certificate_id("L-1", "S.2", 3)
    assert a == register.certificate_id("L-1", "S.2", 3) == "CAL/L-1/S.2/R3"
    # lot/serial names that would collide with a '-' separator stay distinct
    assert register.certificate_id("A-B", "C", 1) != register.certificate_id("A", "B-C", 1)
    assert a.split("/")[1:3] == ["L-1", "S.2"]


def test_content_hash_ignores_id_fields_and_formatting():
    r = fake_results()
    h = register.content_sha256(r)
    assert h == register.content_sha256({**r, "certificate_id": "X", "revision": 9,
                                         "supersedes": "Y"})
    assert h == register.content_sha256(json.loads(json.dumps(r, indent=4)))
    assert h != register.content_sha256(fake_results(k1=1.3000001))


def test_unchanged_rerun_issues_nothing_new(loc):
    with register.Register(loc) as reg:
        cid1, pdf1, st1 = issue(reg, fake_results())
        cid2, pdf2, st2 = issue(reg, fake_results())
        assert (cid1, st1) == ("CAL/L1/S1/R1", "issued")
        assert (cid2, st2) == (cid1, "unchanged") and pdf1 == pdf2
        assert len(reg.entries()) == 1


def test_changed_results_give_a_new_revision_that_supersedes(loc):
    with register.Register(loc) as reg:
        c1, p1, _ = issue(reg, fake_results(k1=1.3))
        c2, p2, s2 = issue(reg, fake_results(k1=1.31))
        c3, p3, s3 = issue(reg, fake_results(k1=1.31))        # rerun of the new data
        assert c2 == "CAL/L1/S1/R2" and s2 == "issued" and (c3, s3) == (c2, "unchanged")
        e1, e2 = reg.get(c1), reg.get(c2)
        assert e1["superseded_by"] == c2 and e2["supersedes"] == c1
        assert e2["superseded_by"] is None
        assert [e["certificate_id"] for e in reg.entries()] == [c1, c2]   # old entry kept
        assert json.loads(cert_pdf.pdf_attachments(p2)["results.json"][0])["supersedes"] == c1
        # reverting to the first data is again a change: revision 3, not a reuse of R1
        c4, _, _ = issue(reg, fake_results(k1=1.3))
        assert c4 == "CAL/L1/S1/R3" and reg.get(c2)["superseded_by"] == c4
        # other serials are independent
        c5, _, _ = issue(reg, fake_results(serial="S2"))
        assert c5 == "CAL/L1/S2/R1"


def test_verify_pdf(loc, new_loc):
    with register.Register(loc) as reg:
        c1, p1, _ = issue(reg, fake_results(k1=1.3))
        ok = reg.verify_pdf(p1)
        assert ok["ok"] and ok["certificate_id"] == c1
        # a changed byte fails the PDF hash
        tampered = p1 + b"% appended\n"
        assert tampered != p1
        bad = reg.verify_pdf(tampered)
        assert not bad["ok"] and not {c["check"]: c["ok"] for c in bad["checks"]}["PDF hash"]
        # after a new revision the old PDF is reported as superseded
        c2, p2, _ = issue(reg, fake_results(k1=1.31))
        old = reg.verify_pdf(p1)
        assert not old["ok"]
        assert {c["check"]: c["ok"] for c in old["checks"]} == {
            "registered": True, "PDF hash": True, "embedded results": True, "revision": True,
            "signature": True, "current": False}
        assert reg.verify_pdf(p2)["ok"]
        # a certificate from another register is unknown here
    with register.Register(new_loc()) as other:
        assert not other.verify_pdf(p2)["ok"]


def test_conflicting_content_under_an_existing_id_is_refused(loc):
    with register.Register(loc) as reg:
        issue(reg, fake_results(k1=1.3))
        cid = register.certificate_id("L1", "S1", 1)
        with pytest.raises(register.RegisterError):
            reg.record("L1", "S1", 1, cid, "f" * 64, "0" * 64, "2026-12-01", None)
        with pytest.raises(register.RegisterError):    # R2 must supersede the current R1
            reg.record("L1", "S1", 2, register.certificate_id("L1", "S1", 2), "e" * 64,
                       "0" * 64, "2026-12-01", None)
        assert len(reg.entries()) == 1


def test_withdrawn_certificate_fails_verification_and_comes_back_only_as_a_new_revision(
        loc):
    with register.Register(loc) as reg:
        res = fake_results()
        c1, pdf1, _ = issue(reg, res)
        assert reg.verify_pdf(pdf1)["ok"]
        why = "serial rejected on a later run: S1/tumble/OA/T+20/cycle1.csv line 11: bad"
        assert reg.withdraw("L1", "S1", why) == c1
        assert reg.withdraw("L1", "S1", "again") is None          # withdrawn once
        assert reg.withdraw("L1", "nobody", why) is None          # nothing to withdraw
        e = reg.get(c1)
        assert e["withdrawn_utc"] and e["withdrawn_reason"] == why and e["superseded_by"] is None
        v = reg.verify_pdf(pdf1)
        cur = next(c for c in v["checks"] if c["check"] == "current")
        assert not v["ok"] and not cur["ok"] and "withdrawn" in cur["detail"] \
            and "cycle1.csv line 11" in cur["detail"]
        # the same statement accepted again: the next revision, superseding the withdrawn one
        c2, pdf2, state = issue(reg, res)
        assert (c2, state) == ("CAL/L1/S1/R2", "issued")
        assert reg.get(c1)["superseded_by"] == c2 and reg.get(c1)["withdrawn_utc"]
        assert reg.verify_pdf(pdf2)["ok"] and not reg.verify_pdf(pdf1)["ok"]
        assert reg.get(c2)["withdrawn_utc"] is None


SCHEMA_3 = [  # the register as schema version 3 wrote it (before the DCC hash)
    "CREATE TABLE certificates (certificate_id VARCHAR(300) PRIMARY KEY, lot VARCHAR(120) "
    "NOT NULL, serial VARCHAR(120) NOT NULL, revision INTEGER NOT NULL, content_sha256 "
    "CHAR(64) NOT NULL, pdf_sha256 CHAR(64) NOT NULL, issue_date CHAR(10) NOT NULL, "
    "supersedes VARCHAR(300), superseded_by VARCHAR(300), software_version VARCHAR(200), "
    "recorded_utc VARCHAR(32) NOT NULL, withdrawn_utc VARCHAR(32), withdrawn_reason "
    "VARCHAR(2000), UNIQUE (lot, serial, revision))",
    "CREATE TABLE verifications (certificate_id VARCHAR(300) NOT NULL, software_version "
    "VARCHAR(200) NOT NULL, code_sha256 CHAR(64) NOT NULL, recorded_utc VARCHAR(32) NOT "
    "NULL, PRIMARY KEY (certificate_id, software_version, code_sha256))",
    "CREATE TABLE register_info (name VARCHAR(60) PRIMARY KEY, value VARCHAR(200) NOT NULL)",
    "INSERT INTO register_info VALUES ('schema_version', '3')",
]


def columns(loc, table="certificates"):
    c = register_db.Connection(loc, readonly=True)
    try:
        return [d[0] for d in c.x(f"SELECT * FROM {table} WHERE 1 = 0").description]
    finally:
        c.close()


def test_a_register_of_schema_3_is_migrated_to_4_keeping_its_rows(loc):
    for sql in SCHEMA_3:
        raw(loc, sql)
    raw(loc, "INSERT INTO certificates VALUES ('CAL/L/S/R1', 'L', 'S', 1, ?, ?, '2026-01-01', "
        "NULL, NULL, 'accelcal 0.0.9', '2026-01-01T00:00:00Z', NULL, NULL)",
        ("a" * 64, "b" * 64))
    # a chunk job of the new software reads the old register before any migration
    with register.Register(loc, readonly=True) as ro:
        e = ro.current("L", "S")
        assert e["dcc_sha256"] == "" and e["pdf_sha256"] == "b" * 64
        with pytest.raises(register.RegisterError):   # read only: no write goes through
            ro.withdraw("L", "S", "no")
    assert "dcc_sha256" not in columns(loc)
    with register.Register(loc) as reg:
        e = reg.get("CAL/L/S/R1")
        assert e["content_sha256"] == "a" * 64 and e["withdrawn_utc"] is None
        assert e["dcc_sha256"] == ""
        assert reg.withdraw("L", "S", "gone") == "CAL/L/S/R1"
        assert reg.conn.version() == register.SCHEMA_VERSION == 4
        applied = reg._x("SELECT version FROM schema_migrations ORDER BY version").fetchall()
        assert [r[0] for r in applied] == [4]      # only what the register lacked
    assert columns(loc)[-1] == "dcc_sha256"


def test_a_new_register_has_every_migration_and_refuses_a_newer_schema(loc):
    register.Register(loc).close()
    assert set(register.COLUMNS) == set(columns(loc))
    assert set(columns(loc, "verifications")) == set(register.VERIFICATION_COLUMNS)
    with register.Register(loc) as reg:    # opening again applies nothing more
        rows = reg._x("SELECT version, description FROM schema_migrations ORDER BY "
                      "version").fetchall()
        assert [r[0] for r in rows] == [m[0] for m in register_db.MIGRATIONS] == [1, 2, 3, 4]
    raw(loc, "UPDATE register_info SET value = '5' WHERE name = 'schema_version'")
    for readonly in (False, True):
        with pytest.raises(register.RegisterError, match="schema version 5, newer"):
            register.Register(loc, readonly=readonly)


def test_locations_parse_and_a_url_with_a_password_is_refused_without_showing_it():
    assert register.parse_location("sqlite:///abs/r.db") == ("sqlite", "/abs/r.db")
    assert register.parse_location("sqlite:rel/r.db") == ("sqlite", "rel/r.db")
    assert register.parse_location("postgresql://h/db")[0] == "postgresql"
    for url in ("postgresql://lab:s3cr3t-pw@db.example/register",
                "postgresql:///register?host=/run/postgresql&password=s3cr3t-pw"):
        for call in (lambda u=url: register.Register(u),
                     lambda u=url: register.register_location({"register": {"path": u}}, "r")):
            with pytest.raises(register.RegisterError, match="carries a password") as e:
                call()
            assert "s3cr3t-pw" not in str(e.value) and "***" in str(e.value)
    assert register.redact("postgresql://u:pw@h/d") == "postgresql://u:***@h/d"


def test_register_of_an_earlier_version_is_upgraded_in_place(tmp_path):
    """A register created with the first schema (fewer columns) keeps its rows and works."""
    db = sqlite3.connect(tmp_path / "old.sqlite")
    db.execute("CREATE TABLE certificates (certificate_id TEXT PRIMARY KEY, lot TEXT NOT NULL, "
               "serial TEXT NOT NULL, revision INTEGER NOT NULL, content_sha256 TEXT NOT NULL, "
               "issue_date TEXT NOT NULL, supersedes TEXT, UNIQUE (lot, serial, revision))")
    db.execute("INSERT INTO certificates VALUES ('CAL/L1/S1/R1', 'L1', 'S1', 1, ?, "
               "'2026-11-01', NULL)", ("a" * 64,))
    db.commit()
    db.close()
    with register.Register(tmp_path / "old.sqlite") as reg:
        cid, pdf, state = issue(reg, fake_results())
        assert (cid, state) == ("CAL/L1/S1/R2", "issued")
        assert reg.get("CAL/L1/S1/R1")["superseded_by"] == cid
        assert reg.verify_pdf(pdf)["ok"]


def test_default_location_is_under_the_results_root(tmp_path):
    cfg = {"register": {"path": "register.sqlite"}}
    assert register.register_location(cfg, tmp_path / "res") == str(tmp_path / "res" /
                                                                     "register.sqlite")
    cfg = {"register": {"path": str(tmp_path / "lab" / "reg.sqlite")}}
    assert register.register_location(cfg, tmp_path / "res") == str(tmp_path / "lab" /
                                                                     "reg.sqlite")


# --- end to end through the runner: new data -> new revision on the certificate ----------

def bump_one_reading(cycle_csv):
    """Change the last digit of one voltage reading (new data for the serial)."""
    lines = cycle_csv.read_text().splitlines()
    for i, ln in enumerate(lines):
        parts = ln.split(",")
        if len(parts) == 5 and parts[1] == "1" and parts[2] == "FS":
            v = parts[3]
            parts[3] = v[:-1] + ("1" if v[-1] != "1" else "2")
            lines[i] = ",".join(parts)
            break
    cycle_csv.write_text("\n".join(lines) + "\n")


# the pipeline cases on PostgreSQL: make test-slow (the register's own cases run on both)
ENGINES_SLOW_PG = ["sqlite", pytest.param("postgresql", marks=pytest.mark.slow)]


@pytest.fixture(scope="module", params=ENGINES_SLOW_PG)
def two_runs(tmp_path_factory, request):
    base = tmp_path_factory.mktemp("reg")
    cfg = suite_config()
    cfg["register"] = {"enabled": True, "path": str(base / "lab" / "register.sqlite")
                       if request.param == "sqlite" else _pgserver.fresh_url()}
    arch = base / "archive"
    truths = simulate.write_lot(arch, "LR-1", n_serials=1, seed=8, stand=FAST_STAND)
    s = next(iter(truths))
    out = base / "results" / "LR-1"
    issue_job.run_chunk(arch / "LR-1", out, [s], cfg, base / "st1.json")
    first = (out / s / "certificate.pdf").read_bytes()
    (base / "first.pdf").write_bytes(first)
    # unchanged rerun into a fresh results folder, same (lab) register
    out2 = base / "results2" / "LR-1"
    issue_job.run_chunk(arch / "LR-1", out2, [s], cfg, base / "st2.json")
    again = (out2 / s / "certificate.pdf").read_bytes()
    bump_one_reading(arch / "LR-1" / s / "tumble" / "OA" / "T+20" / "cycle1.csv")
    issue_job.run_chunk(arch / "LR-1", out, [s], cfg, base / "st3.json")
    return {"base": base, "cfg": cfg, "serial": s, "first": first, "again": again,
            "new": (out / s / "certificate.pdf").read_bytes(),
            "new_res": json.loads((out / s / "results.json").read_text()),
            "reg": cfg["register"]["path"]}


def test_runner_unchanged_rerun_same_id_same_bytes(two_runs):
    assert two_runs["again"] == two_runs["first"]


def test_runner_new_data_new_revision_names_the_old(two_runs):
    s = two_runs["serial"]
    old_id, new_id = f"CAL/LR-1/{s}/R1", f"CAL/LR-1/{s}/R2"
    res = two_runs["new_res"]
    assert res["certificate_id"] == new_id and res["revision"] == 2
    assert res["supersedes"] == old_id
    text = " ".join(" ".join(cert_pdf.pdf_page_texts(two_runs["new"])).split())
    assert f"replaces certificate {old_id}" in text
    with register.Register(two_runs["reg"]) as reg:
        rows = reg.entries(serial=s)
        assert [r["certificate_id"] for r in rows] == [old_id, new_id]
        assert rows[0]["superseded_by"] == new_id and rows[1]["superseded_by"] is None


def test_cli_list_and_verify(two_runs):
    base = two_runs["base"]
    cli = [sys.executable, str(ROOT / "scripts" / "register_cli.py"),
           "--register", two_runs["reg"]]
    p = subprocess.run(cli + ["list"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "R1" in p.stdout and "superseded by" in p.stdout and "2 entries" in p.stdout
    new_pdf = base / "results" / "LR-1" / two_runs["serial"] / "certificate.pdf"
    p = subprocess.run(cli + ["verify", str(new_pdf)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "VALID" in p.stdout, p.stdout + p.stderr
    p = subprocess.run(cli + ["verify", str(base / "first.pdf")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 1 and "superseded by" in p.stdout, p.stdout + p.stderr


def issued_once(tmp_path, loc, lot, seed):
    """A one-serial lot run once in-process with its own register: (cfg, archive, serial,
    lot results folder)."""
    cfg = suite_config()
    cfg["register"] = {"enabled": True, "path": str(loc)}
    arch = tmp_path / "archive"
    (s,) = simulate.write_lot(arch, lot, n_serials=1, seed=seed, stand=FAST_STAND)
    out = tmp_path / "results" / lot
    issue_job.run_chunk(arch / lot, out, [s], cfg, tmp_path / "st.json")
    return cfg, arch, s, out


@pytest.mark.parametrize("db_kind", ENGINES_SLOW_PG, indirect=True)
def test_lost_file_that_cannot_be_remade_identically_is_reissued(tmp_path, loc):
    """Same statement, file lost, and the registered PDF bytes cannot be reproduced (as
    after a renderer change): the next revision is issued, superseding the lost one."""
    cfg, arch, s, out = issued_once(tmp_path, loc, "LR-2", 9)
    first = json.loads((out / s / "results.json").read_text())
    # unchanged rerun with the file intact: kept, nothing new
    (out / s / ".stamp.json").unlink()
    issue_job.run_chunk(arch / "LR-2", out, [s], cfg, tmp_path / "st.json")
    st = json.loads((tmp_path / "st.json").read_text())["serials"][0]
    assert st["issue"]["action"] == "kept" and st["certificate_id"] == first["certificate_id"]
    raw(loc, "UPDATE certificates SET pdf_sha256 = ? WHERE certificate_id = ?",
        ("0" * 64, first["certificate_id"]))   # the registered bytes: not reproducible
    (out / s / "certificate.pdf").unlink()
    issue_job.run_chunk(arch / "LR-2", out, [s], cfg, tmp_path / "st.json")
    st = json.loads((tmp_path / "st.json").read_text())["serials"][0]
    assert st["issue"]["action"] == "reissued"
    assert st["certificate_id"] == f"CAL/LR-2/{s}/R2" and st["supersedes"] == f"CAL/LR-2/{s}/R1"
    with register.Register(loc) as reg:
        rows = reg.entries(serial=s)
        assert [r["content_sha256"] for r in rows] == [rows[0]["content_sha256"]] * 2
        assert rows[0]["superseded_by"] == rows[1]["certificate_id"]
        assert reg.verify_pdf(out / s / "certificate.pdf")["ok"]


@pytest.mark.parametrize("db_kind", ENGINES_SLOW_PG, indirect=True)
def test_entry_of_a_register_that_hashed_the_version_is_upgraded_not_revised(tmp_path, loc):
    """Registers before schema 2 hashed the software version too: the same statement found
    again keeps the certificate and the entry's hash becomes the statement hash."""
    cfg, arch, s, out = issued_once(tmp_path, loc, "LR-3", 10)
    res = json.loads((out / s / "results.json").read_text())
    statement = register.content_sha256(res)
    old = register.legacy_content_sha256(res, "accelcal 208f052")
    assert old != statement
    raw(loc, "UPDATE certificates SET content_sha256 = ?, software_version = ?",
        (old, "accelcal 208f052"))
    # what the old version wrote: its version in the provenance (the PDF stays the one issued)
    (out / s / ".stamp.json").unlink()
    issue_job.run_chunk(arch / "LR-3", out, [s], cfg, tmp_path / "st.json")
    with register.Register(loc) as reg:
        (row,) = reg.entries(serial=s)
        assert row["certificate_id"] == res["certificate_id"]
        assert row["content_sha256"] == statement


# --- DCC hash (interface with issue 25) -------------------------------------------------

DCC_XML = (b'<?xml version="1.0" encoding="UTF-8"?>\n<dcc:digitalCalibrationCertificate '
           b'xmlns:dcc="https://ptb.de/dcc"><dcc:administrativeData/>'
           b'</dcc:digitalCalibrationCertificate>\n')


def issue_with_dcc(reg, res, folder, dcc=DCC_XML, embed=True, date="2026-12-01"):
    """A certificate whose PDF embeds ``dcc`` (or not), written with the DCC beside it."""
    csha = register.content_sha256(res)
    cid = register.certificate_id(res["lot"], res["serial"], 1)
    res = {**res, "certificate_id": cid, "revision": 1, "supersedes": None}
    att = [{"name": "results.json", "data": json.dumps(res).encode()}]
    if embed:
        att.append({"name": register.DCC_NAME, "data": dcc})
    pdf = cert_render.html_to_pdf(f"<html><body><p>{cid}</p></body></html>",
                                  attachments=att, date=date)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "certificate.pdf").write_bytes(pdf)
    (folder / register.DCC_NAME).write_bytes(dcc)
    state = reg.record(res["lot"], res["serial"], 1, cid, csha, hashlib.sha256(pdf).hexdigest(),
                       date, None, "t", dcc_sha=hashlib.sha256(DCC_XML).hexdigest())
    return folder / "certificate.pdf", state


def dcc_checks(out):
    return {c["check"]: c["ok"] for c in out["checks"] if c["check"].startswith("DCC")}


def test_a_registered_dcc_is_checked_inside_the_pdf_and_beside_it(loc, tmp_path):
    want = hashlib.sha256(DCC_XML).hexdigest()
    with register.Register(loc) as reg:
        pdf, state = issue_with_dcc(reg, fake_results(serial="S1"), tmp_path / "S1")
        assert state == "issued" and reg.get("CAL/L1/S1/R1")["dcc_sha256"] == want
        out = reg.verify_pdf(pdf)
        assert out["ok"] and dcc_checks(out) == {"DCC embedded": True, "DCC file": True}
        # the file beside the PDF altered (one byte), then gone
        (pdf.parent / register.DCC_NAME).write_bytes(DCC_XML.replace(b"UTF-8", b"utf-8"))
        out = reg.verify_pdf(pdf)
        assert not out["ok"] and dcc_checks(out) == {"DCC embedded": True, "DCC file": False}
        assert want in next(c["detail"] for c in out["checks"] if c["check"] == "DCC file")
        (pdf.parent / register.DCC_NAME).unlink()
        assert dcc_checks(reg.verify_pdf(pdf)) == {"DCC embedded": True, "DCC file": False}
        # given as bytes: nothing beside it to check, unless named
        assert dcc_checks(reg.verify_pdf(pdf.read_bytes()))["DCC file"] is False
        dcc = tmp_path / "elsewhere.xml"
        dcc.write_bytes(DCC_XML)
        assert reg.verify_pdf(pdf.read_bytes(), dcc_path=dcc)["ok"]
        # a PDF that embeds another DCC, or none, than the register records
        pdf2, _ = issue_with_dcc(reg, fake_results(serial="S2"), tmp_path / "S2",
                                 dcc=DCC_XML + b"\n")
        assert dcc_checks(reg.verify_pdf(pdf2)) == {"DCC embedded": False, "DCC file": False}
        pdf3, _ = issue_with_dcc(reg, fake_results(serial="S3"), tmp_path / "S3", embed=False)
        out = reg.verify_pdf(pdf3)
        assert not out["ok"] and dcc_checks(out) == {"DCC embedded": False, "DCC file": True}
        # a certificate without a DCC: no DCC check at all
        _, plain, _ = issue(reg, fake_results(serial="S4"))
        assert reg.get("CAL/L1/S4/R1")["dcc_sha256"] == ""
        assert reg.verify_pdf(plain)["ok"] and dcc_checks(reg.verify_pdf(plain)) == {}


def cli(*args, env=None):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "register_cli.py"), *args],
                          capture_output=True, text=True, timeout=120, env=env)


def test_cli_verify_checks_the_dcc_and_export_lists_every_row(loc, tmp_path):
    with register.Register(loc) as reg:
        pdf, _ = issue_with_dcc(reg, fake_results(serial="S1"), tmp_path / "S1")
        reg.reverified("CAL/L1/S1/R1", "accelcal 9.9", "c" * 64)
        reg.withdraw("L1", "S1", "a, quoted \"reason\"")
    p = cli("--register", str(loc), "verify", str(pdf))
    assert p.returncode == 1 and "[FAIL] current: withdrawn" in p.stdout, p.stdout + p.stderr
    assert "[ok] DCC embedded" in p.stdout and "[ok] DCC file" in p.stdout
    (pdf.parent / register.DCC_NAME).write_bytes(b"<other/>")
    p = cli("--register", str(loc), "verify", str(pdf))
    assert "[FAIL] DCC file" in p.stdout
    out = tmp_path / "audit.csv"
    p = cli("--register", str(loc), "export", "--output", str(out))
    assert p.returncode == 0, p.stderr
    import csv
    rows = list(csv.DictReader(out.open(newline="")))
    assert [r["record"] for r in rows] == ["certificate", "verification"]
    assert rows[0]["certificate_id"] == "CAL/L1/S1/R1" and rows[0]["withdrawn_reason"] == \
        'a, quoted "reason"' and rows[0]["dcc_sha256"] == hashlib.sha256(DCC_XML).hexdigest()
    assert rows[1]["software_version"] == "accelcal 9.9" and rows[1]["code_sha256"] == "c" * 64


def test_migrate_copies_every_row_and_refuses_a_non_empty_target(loc, tmp_path):
    src = tmp_path / "src.sqlite"
    with register.Register(src) as reg:
        issue(reg, fake_results(k1=1.3))
        issue(reg, fake_results(k1=1.31))                 # R2 supersedes R1
        issue(reg, fake_results(serial="S2"))
        reg.withdraw("L1", "S2", "rejected later")
        reg.reverified("CAL/L1/S1/R2", "accelcal 2", "d" * 64)
        want_rows, want_ver = reg.entries(), reg.verifications()
    p = cli("migrate", "--from", str(src), "--to", str(loc))
    assert p.returncode == 0 and "copied 3 certificates and 1 re-verifications" in p.stdout, \
        p.stdout + p.stderr
    with register.Register(loc) as reg:
        assert reg.entries() == want_rows and reg.verifications() == want_ver
        assert reg.get("CAL/L1/S1/R1")["superseded_by"] == "CAL/L1/S1/R2"
        assert reg.current("L1", "S2")["withdrawn_reason"] == "rejected later"
    p = cli("migrate", "--from", str(src), "--to", str(loc))     # the target now holds rows
    assert p.returncode == 2 and "is not empty" in p.stderr
    with register.Register(loc) as reg:
        assert reg.entries() == want_rows


def test_a_server_that_is_down_or_a_wrong_password_fails_loudly_and_never_shows_it(
        tmp_path, monkeypatch):
    s = _pgserver.server()
    down = f"postgresql://accelcal@/register?host={tmp_path}"    # no server on that socket
    with pytest.raises(register.RegisterError, match="cannot connect to the register") as e:
        register.Register(down)
    assert str(tmp_path) in str(e.value)
    monkeypatch.delenv("PGPASSFILE")
    monkeypatch.setenv("PGPASSWORD", "wrong-pw-7f3a")
    with pytest.raises(register.RegisterError, match="password authentication failed") as e:
        register.Register(s["PGTEST_URL"])
    assert "wrong-pw-7f3a" not in str(e.value)
    p = cli("--register", s["PGTEST_URL"], "list", env={**os.environ})
    assert p.returncode == 2 and "password authentication failed" in p.stderr
    assert "wrong-pw-7f3a" not in p.stdout + p.stderr and "Traceback" not in p.stderr


def test_a_connection_dropped_mid_transaction_enters_nothing_and_the_retry_completes():
    url = _pgserver.fresh_url()
    with register.Register(url) as reg:
        pid = reg._x("SELECT pg_backend_pid()").fetchone()[0]

        def work():
            for n in ("S1", "S2"):
                issue(reg, fake_results(serial=n))
            _pgserver.admin(f"SELECT pg_terminate_backend({pid})")   # the server drops us
            issue(reg, fake_results(serial="S3"))

        with pytest.raises(register.RegisterError, match="rolled back"):
            reg.transaction(work)
    with register.Register(url) as reg:
        assert reg.entries() == []                        # nothing half-entered
        reg.transaction(lambda: [issue(reg, fake_results(serial=n)) for n in ("S1", "S2")])
        assert [e["serial"] for e in reg.entries()] == ["S1", "S2"]


def batch_only(arch, lot, out, cfg):
    """What a batch job does for one lot (run_chunk without the register write)."""
    meta, error, bad, _ = lot_reader.read_lot(arch / lot)
    group = {"lot_dir": str(arch / lot), "out_dir": str(out), "entries": meta["serials"],
             "fields": lot_reader.lot_fields(meta),
             "data_serials": [s["serial"] for s in meta["serials"]]}
    return batch_job.run_batch([group], cfg, out.parent, log=open(os.devnull, "w"))


@pytest.mark.parametrize("db_kind", ENGINES_SLOW_PG, indirect=True)
def test_the_later_of_two_runs_that_chose_the_same_revision_is_refused_then_redone(
        tmp_path, loc):
    """Two runs read the register before either writes it and both choose R1 of one
    serial with different statements: the first enters it, the second is refused with
    the serial named, its batch manifest is set aside and the serial's stamp removed, so
    its next run issues R2 superseding the other run's R1."""
    cfg = suite_config()
    cfg["register"] = {"enabled": True, "path": str(loc)}
    a, b = tmp_path / "arch-a", tmp_path / "arch-b"
    (s,) = simulate.write_lot(a, "LC-1", n_serials=1, seed=12, stand=FAST_STAND)
    shutil.copytree(a, b)
    bump_one_reading(b / "LC-1" / s / "tumble" / "OA" / "T+20" / "cycle1.csv")
    register.Register(loc).close()
    out_a, out_b = tmp_path / "res-a" / "LC-1", tmp_path / "res-b" / "LC-1"
    man_a, man_b = batch_only(a, "LC-1", out_a, cfg), batch_only(b, "LC-1", out_b, cfg)
    with register.Register(loc) as reg:
        assert issue_job.register_statuses(reg, out_a.parent, [man_a])["issued"] == 1
        with pytest.raises(register.RegisterConflict, match="other content") as e:
            issue_job.register_statuses(reg, out_b.parent, [man_b])
        assert e.value.keys == [("LC-1", s)]
        assert [r["content_sha256"] for r in reg.entries()] == \
            [man_a["groups"][0]["serials"][0]["issue"]["content_sha256"]]
    path = tmp_path / "batch0.json"
    path.write_text(json.dumps({**man_b, "groups": [{**man_b["groups"][0],
                                                      "out_dir": "LC-1"}]}))
    assert (out_b / s / ".stamp.json").is_file()
    issue_job.set_aside_stale(out_b.parent, [path], e.value.keys, log=open(os.devnull, "w"))
    assert not path.exists() and path.with_name("batch0.json.stale").is_file()
    assert not (out_b / s / ".stamp.json").exists()
    man_b = batch_only(b, "LC-1", out_b, cfg)             # the next run of b
    st = man_b["groups"][0]["serials"][0]
    assert (st["revision"], st["supersedes"]) == (2, f"CAL/LC-1/{s}/R1")
    with register.Register(loc) as reg:
        assert issue_job.register_statuses(reg, out_b.parent, [man_b])["issued"] == 1
        assert [r["revision"] for r in reg.entries()] == [1, 2]
