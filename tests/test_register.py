"""Register of issued certificates: deterministic ids, revisions, supersession, verification."""
import hashlib
import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from accelcal import simulate
from accelcal.issuance import cert_pdf, cert_render, register
from accelcal.run import issue_job

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}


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


def test_unchanged_rerun_issues_nothing_new(tmp_path):
    with register.Register(tmp_path / "reg.sqlite") as reg:
        cid1, pdf1, st1 = issue(reg, fake_results())
        cid2, pdf2, st2 = issue(reg, fake_results())
        assert (cid1, st1) == ("CAL/L1/S1/R1", "issued")
        assert (cid2, st2) == (cid1, "unchanged") and pdf1 == pdf2
        assert len(reg.entries()) == 1


def test_changed_results_give_a_new_revision_that_supersedes(tmp_path):
    with register.Register(tmp_path / "reg.sqlite") as reg:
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


def test_verify_pdf(tmp_path):
    with register.Register(tmp_path / "reg.sqlite") as reg:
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
    with register.Register(tmp_path / "other.sqlite") as other:
        assert not other.verify_pdf(p2)["ok"]


def test_conflicting_content_under_an_existing_id_is_refused(tmp_path):
    with register.Register(tmp_path / "reg.sqlite") as reg:
        issue(reg, fake_results(k1=1.3))
        cid = register.certificate_id("L1", "S1", 1)
        with pytest.raises(register.RegisterError):
            reg.record("L1", "S1", 1, cid, "f" * 64, "0" * 64, "2026-12-01", None)
        with pytest.raises(register.RegisterError):    # R2 must supersede the current R1
            reg.record("L1", "S1", 2, register.certificate_id("L1", "S1", 2), "e" * 64,
                       "0" * 64, "2026-12-01", None)
        assert len(reg.entries()) == 1


def test_withdrawn_certificate_fails_verification_and_comes_back_only_as_a_new_revision(
        tmp_path):
    with register.Register(tmp_path / "reg.sqlite") as reg:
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


def test_a_register_of_the_previous_schema_gains_the_withdrawal_columns(tmp_path):
    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE certificates (certificate_id VARCHAR(300) PRIMARY KEY, lot "
               "VARCHAR(120) NOT NULL, serial VARCHAR(120) NOT NULL, revision INTEGER NOT NULL,"
               " content_sha256 CHAR(64) NOT NULL, pdf_sha256 CHAR(64) NOT NULL, issue_date "
               "CHAR(10) NOT NULL, supersedes VARCHAR(300), superseded_by VARCHAR(300), "
               "software_version VARCHAR(200), recorded_utc VARCHAR(32) NOT NULL, "
               "UNIQUE (lot, serial, revision))")
    db.execute("INSERT INTO certificates VALUES ('CAL/L/S/R1', 'L', 'S', 1, ?, ?, '2026-01-01',"
               " NULL, NULL, 'accelcal 0.0.9', '2026-01-01T00:00:00Z')", ("a" * 64, "b" * 64))
    db.execute("CREATE TABLE register_info (name VARCHAR(60) PRIMARY KEY, value VARCHAR(200) "
               "NOT NULL)")
    db.execute("INSERT INTO register_info VALUES ('schema_version', '2')")
    db.commit()
    db.close()
    with register.Register(path) as reg:
        e = reg.get("CAL/L/S/R1")
        assert e["content_sha256"] == "a" * 64 and e["withdrawn_utc"] is None
        assert reg.withdraw("L", "S", "gone") == "CAL/L/S/R1"
    db = sqlite3.connect(path)
    assert db.execute("SELECT value FROM register_info WHERE name = 'schema_version'"
                      ).fetchone() == (register.SCHEMA_VERSION,)
    db.close()


def test_schema_is_plain_sql_with_the_required_columns(tmp_path):
    register.Register(tmp_path / "reg.sqlite").close()
    db = sqlite3.connect(tmp_path / "reg.sqlite")
    cols = {r[1] for r in db.execute("PRAGMA table_info(certificates)")}
    assert {"certificate_id", "lot", "serial", "revision", "content_sha256", "issue_date",
            "supersedes", "superseded_by", "pdf_sha256", "withdrawn_utc",
            "withdrawn_reason"} <= cols
    assert register.parse_location("sqlite:///abs/r.db") == ("sqlite", "/abs/r.db")
    assert register.parse_location("postgresql://h/db")[0] == "postgresql"
    with pytest.raises(register.RegisterError):
        register.Register("postgresql://localhost/register")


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


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("reg")
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["register"] = {"enabled": True, "path": str(base / "lab" / "register.sqlite")}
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


def issued_once(tmp_path, lot, seed):
    """A one-serial lot run once in-process with its own register: (cfg, archive, serial,
    lot results folder)."""
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["register"] = {"enabled": True, "path": str(tmp_path / "reg.sqlite")}
    arch = tmp_path / "archive"
    (s,) = simulate.write_lot(arch, lot, n_serials=1, seed=seed, stand=FAST_STAND)
    out = tmp_path / "results" / lot
    issue_job.run_chunk(arch / lot, out, [s], cfg, tmp_path / "st.json")
    return cfg, arch, s, out


def test_lost_file_that_cannot_be_remade_identically_is_reissued(tmp_path):
    """Same statement, file lost, and the registered PDF bytes cannot be reproduced (as
    after a renderer change): the next revision is issued, superseding the lost one."""
    cfg, arch, s, out = issued_once(tmp_path, "LR-2", 9)
    first = json.loads((out / s / "results.json").read_text())
    # unchanged rerun with the file intact: kept, nothing new
    (out / s / ".stamp.json").unlink()
    issue_job.run_chunk(arch / "LR-2", out, [s], cfg, tmp_path / "st.json")
    st = json.loads((tmp_path / "st.json").read_text())["serials"][0]
    assert st["issue"]["action"] == "kept" and st["certificate_id"] == first["certificate_id"]
    db = sqlite3.connect(tmp_path / "reg.sqlite")
    db.execute("UPDATE certificates SET pdf_sha256 = ? WHERE certificate_id = ?",
               ("0" * 64, first["certificate_id"]))   # the registered bytes: not reproducible
    db.commit()
    db.close()
    (out / s / "certificate.pdf").unlink()
    issue_job.run_chunk(arch / "LR-2", out, [s], cfg, tmp_path / "st.json")
    st = json.loads((tmp_path / "st.json").read_text())["serials"][0]
    assert st["issue"]["action"] == "reissued"
    assert st["certificate_id"] == f"CAL/LR-2/{s}/R2" and st["supersedes"] == f"CAL/LR-2/{s}/R1"
    with register.Register(tmp_path / "reg.sqlite") as reg:
        rows = reg.entries(serial=s)
        assert [r["content_sha256"] for r in rows] == [rows[0]["content_sha256"]] * 2
        assert rows[0]["superseded_by"] == rows[1]["certificate_id"]
        assert reg.verify_pdf(out / s / "certificate.pdf")["ok"]


def test_entry_of_a_register_that_hashed_the_version_is_upgraded_not_revised(tmp_path):
    """Registers before schema 2 hashed the software version too: the same statement found
    again keeps the certificate and the entry's hash becomes the statement hash."""
    cfg, arch, s, out = issued_once(tmp_path, "LR-3", 10)
    res = json.loads((out / s / "results.json").read_text())
    statement = register.content_sha256(res)
    old = register.legacy_content_sha256(res, "accelcal 208f052")
    assert old != statement
    db = sqlite3.connect(tmp_path / "reg.sqlite")
    db.execute("UPDATE certificates SET content_sha256 = ?, software_version = ?",
               (old, "accelcal 208f052"))
    db.commit()
    db.close()
    # what the old version wrote: its version in the provenance (the PDF stays the one issued)
    (out / s / ".stamp.json").unlink()
    issue_job.run_chunk(arch / "LR-3", out, [s], cfg, tmp_path / "st.json")
    with register.Register(tmp_path / "reg.sqlite") as reg:
        (row,) = reg.entries(serial=s)
        assert row["certificate_id"] == res["certificate_id"]
        assert row["content_sha256"] == statement
