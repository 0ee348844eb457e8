"""Issue 12 through Snakemake: remade outputs, honest revisions, loud faults, one run at a
time, duplicate lot ids, names that are not wildcard-safe, batches across lots.

Each module fixture runs the real workflow (``snakemake --cores 2``) on small simulated
lots; the steps of one scenario run in order on the same results folder.
"""
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from _shared import snakemake_cmd, suite_config

from accelcal import simulate
from accelcal.issuance import register
from accelcal.run import batch_job, batches, fingerprint, job_files

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}
FAULTS = Path(__file__).resolve().parent / "_faultinject"


def smk(arch, res, *extra, cwd=ROOT, env=None, configfile=None, wait=True):
    # the Snakefile reads the checkout's (cwd's) config/config.yaml; the files given merge in
    cmd = snakemake_cmd(arch, res, *extra, configfiles=[configfile] if configfile else [])
    if not wait:
        return subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env={**os.environ, **(env or {})})
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


def sha(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def reg_rows(path):
    with register.Register(path) as r:
        return [(e["certificate_id"], e["content_sha256"], e["pdf_sha256"], e["superseded_by"])
                for e in r.entries()]


def snapshot(res, lot, serials):
    out = {}
    for s in serials:
        for f in ("results.json", "certificate.pdf", "certificate.dcc.xml"):
            out[f"{s}/{f}"] = (res / lot / s / f).read_bytes()
    for f in ("lot-summary.csv", "lot-summary.html", "rejected.json"):
        out[f] = (res / lot / f).read_bytes()
    return out


def bump_one_reading(cycle_csv):
    lines = cycle_csv.read_text().splitlines()
    for i, ln in enumerate(lines):
        parts = ln.split(",")
        if len(parts) == 5 and parts[1] == "1" and parts[2] == "FS":
            parts[3] = parts[3][:-1] + ("1" if parts[3][-1] != "1" else "2")
            lines[i] = ",".join(parts)
            break
    cycle_csv.write_text("\n".join(lines) + "\n")


def repo_copy(dst, version):
    """A copy of the repository (what runs), with another VERSION.

    Run it with :func:`copy_env`: its own sources of accelcal come first on the path,
    ahead of the checkout's editable install (another installed version).
    """
    dst.mkdir(parents=True)
    for name in ("Snakefile", "scripts", "workflow", "templates", "config", "profiles",
                 "README.md"):
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dst / name)
    (dst / "VERSION").write_text(version + "\n")
    return dst


def copy_env(copy):
    return {"PYTHONPATH": str(Path(copy) / "scripts")}


LOT = "LI-1"


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("issue")
    arch, res = base / "archive", base / "results"
    truths = simulate.write_lot(arch, LOT, n_serials=2, seed=12, stand=FAST_STAND)
    reg_path = base / "lab" / "register.sqlite"
    extra = base / "register.yaml"
    extra.write_text(yaml.safe_dump({"register": {"enabled": True, "path": str(reg_path)}}))
    p = smk(arch, res, configfile=extra)
    assert p.returncode == 0, p.stderr[-3000:]
    serials = sorted(truths)
    return {"base": base, "arch": arch, "res": res, "reg": reg_path, "extra": extra,
            "serials": serials, "first": snapshot(res, LOT, serials),
            "rows": reg_rows(reg_path)}


def test_deleted_truncated_or_edited_outputs_are_remade_identically_without_new_revision(world):
    res, (s0, s1) = world["res"], world["serials"]
    assert [r[0] for r in world["rows"]] == [f"CAL/{LOT}/{s0}/R1", f"CAL/{LOT}/{s1}/R1"]
    d = res / LOT
    pdf0 = d / s0 / "certificate.pdf"
    pdf0.write_bytes(pdf0.read_bytes()[: pdf0.stat().st_size // 2])          # truncated
    (d / s0 / "results.json").unlink()                                       # deleted
    r1 = json.loads((d / s1 / "results.json").read_text())
    r1["coefficients"]["K1"]["value"] *= 1.001                               # edited by hand
    (d / s1 / "results.json").write_text(json.dumps(r1, indent=1) + "\n")  # (its PDF intact)
    (d / s0 / "certificate.dcc.xml").unlink()                                # DCC deleted
    x1 = d / s1 / "certificate.dcc.xml"
    x1.write_bytes(x1.read_bytes().replace(b"<dcc:value>", b"<dcc:value>0", 1))  # DCC edited
    (d / "lot-summary.csv").write_text("serial,status\n")                   # summary edited
    p = smk(world["arch"], res, configfile=world["extra"])
    assert p.returncode == 0, p.stderr[-3000:]
    assert snapshot(res, LOT, world["serials"]) == world["first"]           # byte-identical
    assert reg_rows(world["reg"]) == world["rows"]                           # no new revision
    with register.Register(world["reg"]) as r:
        assert r.verify_pdf(d / s0 / "certificate.pdf")["ok"]
        assert r.verify_pdf(d / s1 / "certificate.pdf")["ok"]
    p = smk(world["arch"], res, "--dry-run", configfile=world["extra"])
    assert p.returncode == 0 and "Nothing to be done" in p.stdout + p.stderr


def test_touched_input_issues_nothing_and_version_comes_from_the_version_file(world):
    res, (s0, _) = world["res"], world["serials"]
    f = world["arch"] / LOT / s0 / "tumble" / "OA" / "T+20" / "cycle1.csv"
    os.utime(f, ns=(time.time_ns(), time.time_ns() + 10**9))                # touched, same bytes
    before = (res / LOT / s0 / "certificate.pdf").stat().st_mtime_ns
    p = smk(world["arch"], res, configfile=world["extra"])
    assert p.returncode == 0, p.stderr[-3000:]
    assert (res / LOT / s0 / "certificate.pdf").stat().st_mtime_ns == before
    assert reg_rows(world["reg"]) == world["rows"]
    version = (ROOT / "VERSION").read_text().strip()
    assert fingerprint.software_version() == f"accelcal {version}"
    got = json.loads((res / LOT / s0 / "results.json").read_text())["provenance"]
    assert got["software_version"] == f"accelcal {version}"
    import inspect

    src = inspect.getsource(fingerprint.software_version).split('"""')[2]   # the code, not the doc
    assert "subprocess" not in src and "git" not in src


def test_new_version_same_statement_keeps_the_certificate_and_records_reverification(world):
    res, (s0, s1) = world["res"], world["serials"]
    copy = repo_copy(world["base"] / "repo-next", "9.9.9-test")
    # s0's certificate is intact: kept as it is; s1's was lost: the new version remakes it
    # byte-identically (rendered as the version that issued it)
    (res / LOT / s1 / "certificate.pdf").unlink()
    before = (res / LOT / s0 / "certificate.pdf").stat().st_mtime_ns
    # a new software version reruns every batch (its version is a param; a fresh copy has
    # no Snakemake metadata, so the rerun is asked for explicitly)
    p = smk(world["arch"], res, "--forcerun", "calibrate_batch", cwd=copy,
            configfile=world["extra"], env=copy_env(copy))
    assert p.returncode == 0, p.stderr[-3000:]
    assert snapshot(res, LOT, world["serials"]) == world["first"]           # as issued
    assert (res / LOT / s0 / "certificate.pdf").stat().st_mtime_ns == before
    assert reg_rows(world["reg"]) == world["rows"]                           # no new revision
    with register.Register(world["reg"]) as r:
        seen = {(v["certificate_id"], v["software_version"]) for v in r.verifications()}
    for s in world["serials"]:
        assert (f"CAL/{LOT}/{s}/R1", "accelcal 9.9.9-test") in seen
    manifests = [json.loads(q.read_text()) for q in (res / ".accelcal" / "batches").glob(
        "batch*.json")]
    actions = {st["serial"]: st["issue"]["action"] for m in manifests for g in m["groups"]
               for st in g["serials"]}
    assert actions == {s0: "kept", s1: "restored"}                           # really re-checked


@pytest.mark.slow
def test_disk_full_fails_the_job_loudly_registers_nothing_and_is_retried(world):
    res, (s0, s1) = world["res"], world["serials"]
    bump_one_reading(world["arch"] / LOT / s1 / "tumble" / "OA" / "T+20" / "cycle1.csv")
    env = {"PYTHONPATH": str(FAULTS), "ACCELCAL_TEST_FAULT": "enospc"}
    p = smk(world["arch"], res, configfile=world["extra"], env=env)
    assert p.returncode != 0
    logs = "".join(q.read_text() for q in (res / ".accelcal" / "logs").glob("batch*.log"))
    assert "Traceback (most recent call last)" in logs and "No space left on device" in logs
    assert "SOFTWARE FAULT" in logs
    assert reg_rows(world["reg"]) == world["rows"]                           # nothing registered
    pdf = (res / LOT / s1 / "certificate.pdf").read_bytes()
    assert pdf == world["first"][f"{s1}/certificate.pdf"]
    assert (res / LOT / s1 / "results.json").read_bytes() == world["first"][f"{s1}/results.json"]
    rej = json.loads((res / LOT / "rejected.json").read_text())
    assert rej == []                                                          # not "bad data"
    # the next run (disk space back) retries and issues the new revision
    p = smk(world["arch"], res, configfile=world["extra"])
    assert p.returncode == 0, p.stderr[-3000:]
    rows = reg_rows(world["reg"])
    assert [r[0] for r in rows] == [f"CAL/{LOT}/{s0}/R1", f"CAL/{LOT}/{s1}/R1",
                                    f"CAL/{LOT}/{s1}/R2"]
    assert rows[1][3] == f"CAL/{LOT}/{s1}/R2"
    new = json.loads((res / LOT / s1 / "results.json").read_text())
    assert new["certificate_id"] == f"CAL/{LOT}/{s1}/R2"
    assert new["supersedes"] == f"CAL/{LOT}/{s1}/R1"
    assert sha(res / LOT / s1 / "certificate.pdf") == rows[2][2]
    pdf = (res / LOT / s0 / "certificate.pdf").read_bytes()
    assert pdf == world["first"][f"{s0}/certificate.pdf"]


@pytest.mark.slow
def test_two_runs_at_once_the_second_is_refused(world, tmp_path):
    """One register shared by two results folders, and one results folder run twice."""
    arch = tmp_path / "archive"
    simulate.write_lot(arch, "LC-1", n_serials=6, seed=13, stand=FAST_STAND)
    # the first run's batch jobs wait before their first certificate until released: it
    # certainly still runs while the other two start, however fast or loaded the machine
    hold = tmp_path / "release"
    first = smk(arch, tmp_path / "res-a", configfile=world["extra"], wait=False,
                env={"PYTHONPATH": str(FAULTS), "ACCELCAL_TEST_FAULT": "hold",
                     "ACCELCAL_TEST_HOLD": str(hold)})
    try:
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and first.poll() is None and \
                not Path(f"{hold}.held").exists():
            time.sleep(0.1)
        assert first.poll() is None, "the first run ended before the second started"
        other = smk(arch, tmp_path / "res-b", configfile=world["extra"])    # same register
        same = smk(arch, tmp_path / "res-a", "--nolock", configfile=world["extra"])
        hold.touch()
        out, err = first.communicate(timeout=600)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, err[-3000:]
    assert other.returncode != 0 and "in use by another run" in other.stderr
    assert "register of issued certificates" in other.stderr
    assert same.returncode != 0 and "in use by another run" in same.stderr
    assert not (tmp_path / "res-b" / "LC-1").exists()
    # the register lists only certificates that exist, with their hashes
    with register.Register(world["reg"]) as r:
        for e in r.entries(lot="LC-1"):
            p = tmp_path / "res-a" / "LC-1" / e["serial"] / "certificate.pdf"
            assert sha(p) == e["pdf_sha256"]
        assert len(r.entries(lot="LC-1")) == 6


@pytest.fixture(scope="module")
def odd_archive(shared_run):
    """Duplicate lot ids, names Snakemake wildcards dislike, a hidden snapshot, a folder
    named like the register, small lots in one run: the session's shared run
    (conftest.shared_run, whose archive holds them beside its other lots)."""
    return (shared_run["base"], shared_run["archive"], shared_run["results"],
            shared_run["log"])


def test_duplicate_lot_ids_are_both_refused_naming_both_folders(odd_archive):
    base, arch, res, log = odd_archive
    for folder in ("LD-X", "LD-X (copy)"):
        rej = json.loads((res / folder / "rejected.json").read_text())
        (entry,) = rej
        assert entry["serial"] == "(whole lot)"
        msg = entry["reasons"][0]["message"]
        assert "'LD-X'" in msg and "LD-X/" in msg and "LD-X (copy)/" in msg
        assert not list((res / folder).glob("*/certificate.pdf"))
    with register.Register(res / ".accelcal" / "register.sqlite") as r:
        assert r.entries(lot="LD-X") == []


def test_names_that_are_not_wildcard_safe_hidden_folders_and_the_register_name(odd_archive,
                                                                              shared_dry_run):
    base, arch, res, log = odd_archive
    lot = res / "Lot [7] {x} é"
    (pdf,) = lot.glob("*/certificate.pdf")
    assert json.loads((pdf.parent / "results.json").read_text())["lot"] == "LQ-7"
    assert json.loads((lot / "rejected.json").read_text()) == []
    assert not (res / ".snapshot").exists() and not (res / ".hidden-lot").exists()
    # a lot folder named like a register file is a lot like any other
    (cert,) = (res / "register.sqlite").glob("*/certificate.pdf")
    with register.Register(res / ".accelcal" / "register.sqlite") as r:
        lots = {e["lot"] for e in r.entries()}
        # the shared run's other lots (LRO-1: its good serial) beside these
        assert lots == {"LQ-7", "LR-8", "LS-9", "LA-1", "LB-2", "LRO-1"}
        assert r.verify_pdf(cert)["ok"]
    # seven lots, most of one serial: two batch jobs for the whole archive (min_jobs 2), not
    # per lot, and one issue job
    assert log.count("(Rule: calibrate_batch)") == 2 and log.count("(Rule: issue)") == 1
    again = shared_dry_run
    assert "Nothing to be done" in again.stdout + again.stderr


def test_lot_grouping_does_not_change_the_jobs(tmp_path):
    """20 lots x 3 serials and 1 lot x 60 serials give the same batches of 30 (50 per job,
    at least 2 jobs); no lot.yaml is read by a batch job."""
    def lot_yaml(d, lot, names):
        d.mkdir(parents=True)
        (d / "lot.yaml").write_text(simulate.lot_yaml_text(
            lot, [(n, 1000.0) for n in names], simulate.DEFAULT_STAND))
        for n in names:
            (d / n).mkdir()

    cfg = suite_config()
    many, one = tmp_path / "many", tmp_path / "one"
    for k in range(20):
        lot_yaml(many / f"L{k:02d}", f"L{k:02d}", [f"S{k:02d}-{j}" for j in range(3)])
    lot_yaml(one / "L", "L", [f"S{k:02d}-{j}" for k in range(20) for j in range(3)])
    pm, po = batches.plan(many, tmp_path / "r", cfg), batches.plan(one, tmp_path / "r", cfg)
    assert [len(b) for b in pm["batches"]] == [len(b) for b in po["batches"]] == [30, 30]
    assert [e["serial"] for b in pm["batches"] for _, e in b] == \
        [e["serial"] for b in po["batches"] for _, e in b]
    groups = batches.batch_groups(pm, 0)
    assert len(groups) == 10 and all(len(g["entries"]) == 3 for g in groups)
    assert all("serials" not in g["fields"] for g in groups)


def test_batch_job_does_not_parse_lot_yaml(tmp_path, monkeypatch):
    from accelcal.archive import lot_reader, yaml_reader

    arch = tmp_path / "archive"
    simulate.write_lot(arch, "LY-1", n_serials=1, seed=18, stand=FAST_STAND)
    cfg = suite_config()
    p = batches.plan(arch, tmp_path / "res", cfg)

    def no(*a, **k):
        raise AssertionError("lot.yaml parsed in a batch job")

    for mod, name in ((lot_reader, "read_lot"), (lot_reader, "load_lot"),
                      (lot_reader, "serial_checks"), (lot_reader, "serial_lines"),
                      (yaml_reader, "safe_load_yaml")):
        monkeypatch.setattr(mod, name, no)
    man = batch_job.run_batch(batches.batch_groups(p, 0), cfg, tmp_path / "res")
    (g,) = man["groups"]
    assert [s["status"] for s in g["serials"]] == ["accepted"]
    assert set(man["files"]) == {f"LY-1/{s['serial']}/{f}" for s in g["serials"]
                                 for f in ("results.json", "certificate.pdf",
                                           "certificate.dcc.xml")}


@pytest.mark.parametrize("exc", [AttributeError("module 'weasyprint' has no attribute 'HTML'"),
                                 OSError(28, "No space left on device"),
                                 __import__("jinja2").TemplateSyntaxError("broken", 3)])
def test_software_faults_are_never_rejections(tmp_path, monkeypatch, exc):
    """A renamed library attribute, a full disk, a broken template: the batch raises with
    the traceback in its log; no status, no stamp, nothing registered."""
    import io

    from accelcal.run import serial, stamps

    arch = tmp_path / "archive"
    truths = simulate.write_lot(arch, "LZ-1", n_serials=1, seed=19, stand=FAST_STAND)
    cfg = suite_config()

    def broken(*a, **k):
        raise exc

    monkeypatch.setattr(serial, "measure", broken)
    p = batches.plan(arch, tmp_path / "res", cfg)
    log = io.StringIO()
    with pytest.raises(job_files.SoftwareFault):
        batch_job.run_batch(batches.batch_groups(p, 0), cfg, tmp_path / "res", log=log)
    assert "Traceback (most recent call last)" in log.getvalue()
    assert type(exc).__name__ in log.getvalue()
    (s,) = truths
    assert not (tmp_path / "res" / "LZ-1" / s / stamps.STAMP_NAME).exists()
    assert not (tmp_path / "res" / ".accelcal" / "register.sqlite").exists()


def test_statement_excludes_software_fields_only():
    res = {"format_version": 1, "lot": "L", "serial": "S", "product": "AL-15",
           "certificate_id": "CAL/L/S/R1", "revision": 1, "supersedes": None,
           "coefficients": {"K1": {"value": 1.3, "U": 1e-6}},
           "conformity": [{"characteristic": "K1", "verdict": "pass"}],
           "provenance": {"inputs": [{"file": "a.csv", "sha256": "0" * 64}],
                          "software_version": "accelcal 1", "templates_sha256": "t" * 64,
                          "config_sha256": "c" * 64}}
    h = register.content_sha256(res)
    other_sw = json.loads(json.dumps(res))
    other_sw["provenance"].update(software_version="accelcal 2", templates_sha256="u" * 64)
    assert register.content_sha256(other_sw) == h
    for path, value in ((("coefficients", "K1", "U"), 2e-6),
                        (("conformity", 0, "verdict"), "fail"),
                        (("provenance", "inputs", 0, "sha256"), "1" * 64),
                        (("provenance", "config_sha256"), "d" * 64)):
        changed = json.loads(json.dumps(res))
        node = changed
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        assert register.content_sha256(changed) != h, path


def test_lock_is_released_when_the_holder_dies(tmp_path):
    lock = tmp_path / "run.lock"
    code = ("import sys, time;"
            "from accelcal.run import batches;"
            "batches.lock_run([sys.argv[1]], ['the results folder']);"
            "print('locked', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(lock)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        probe = ("import sys\nfrom accelcal.run import batches\n"
                 "try:\n batches.lock_run([sys.argv[1]], ['the results folder'])\n"
                 "except batches.RunLocked as e:\n print(e); sys.exit(3)")
        p = subprocess.run([sys.executable, "-c", probe, str(lock)],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 3 and f"pid {holder.pid}" in p.stdout
    finally:
        holder.kill()
        holder.wait()
    p = subprocess.run([sys.executable, "-c", probe, str(lock)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr


def test_plan_cache_spares_the_parse_and_follows_every_change(tmp_path, monkeypatch):
    from accelcal.archive import lot_reader

    arch = tmp_path / "archive"
    d = arch / "LP-1"
    d.mkdir(parents=True)

    def write(names):
        (d / "lot.yaml").write_text(simulate.lot_yaml_text("LP-1", [(n, 1000.0) for n in names],
                                                           simulate.DEFAULT_STAND))
        for n in names:
            (d / n).mkdir(exist_ok=True)

    write(["S-1", "S-2"])
    cfg = suite_config()
    res = tmp_path / "res"
    first = batches.plan(arch, res, cfg, cache=True, write_cache=True)
    real = lot_reader.load_lot
    with monkeypatch.context() as m:       # the cache is used: lot.yaml is not parsed again
        m.setattr(lot_reader, "load_lot",
                  lambda *a: (_ for _ in ()).throw(AssertionError("parsed")))
        assert batches.plan(arch, res, cfg, cache=True) == first
    assert lot_reader.load_lot is real
    write(["S-1", "S-2", "S-3"])           # a serial appended: seen
    p = batches.plan(arch, res, cfg, cache=True, write_cache=True)
    assert p["lots"][0]["names"] == ["S-1", "S-2", "S-3"]
    (d / "S-3").rmdir()                    # its folder removed: rejected from the listing
    p = batches.plan(arch, res, cfg, cache=True)
    assert "no data folder S-3/" in p["lots"][0]["rejects"]["S-3"][0]["message"]


# long (4 Snakemake runs): make test-slow; the same register behaviour is tested in-process
# (test_register.py, test_withdrawn_certificate_fails_verification_and_comes_back_...)
@pytest.mark.slow
def test_a_serial_rejected_on_a_later_run_has_its_certificate_withdrawn_then_reissued(tmp_path):
    """Data corrected the wrong way: the rerun rejects the serial, deletes its certificate
    and marks the registered one withdrawn (with the reason), so a kept copy no longer
    verifies; accepted again (the data restored), it is issued as the next revision, which
    supersedes the withdrawn one, never under the withdrawn id."""
    arch, res = tmp_path / "archive", tmp_path / "results"
    truths = simulate.write_lot(arch, "LW-9", n_serials=2, seed=21, stand=FAST_STAND)
    s0, s1 = sorted(truths)
    reg_path = res / ".accelcal" / "register.sqlite"
    p = smk(arch, res)
    assert p.returncode == 0, p.stderr[-3000:]
    copy_r1 = (res / "LW-9" / s0 / "certificate.pdf").read_bytes()
    other = {f: (res / "LW-9" / s1 / f).read_bytes() for f in ("results.json", "certificate.pdf")}
    cyc = arch / "LW-9" / s0 / "tumble" / "OA" / "T+20" / "cycle1.csv"
    good = cyc.read_bytes()
    lines = good.decode().split("\n")
    lines[10] = lines[10].replace(",FS,", ",FS,x")
    cyc.write_text("\n".join(lines))
    p = smk(arch, res)
    assert p.returncode == 0, p.stderr[-3000:]
    rejected = json.loads((res / "LW-9" / "rejected.json").read_text())
    assert [r["serial"] for r in rejected] == [s0]
    assert not (res / "LW-9" / s0 / "certificate.pdf").exists()
    with register.Register(reg_path) as r:
        e = r.get(f"CAL/LW-9/{s0}/R1")
        assert e["withdrawn_utc"] and "cycle1.csv" in e["withdrawn_reason"]
        assert e["withdrawn_reason"].startswith("serial rejected on a later run")
        v = r.verify_pdf(copy_r1)
        assert not v["ok"] and any(c["check"] == "current" and "withdrawn" in c["detail"]
                                   for c in v["checks"])
        assert r.get(f"CAL/LW-9/{s1}/R1")["withdrawn_utc"] is None
    assert {f: (res / "LW-9" / s1 / f).read_bytes() for f in other} == other   # kept
    assert "'withdrawn': 1" in (res / ".accelcal" / "logs" / "issue.log").read_text()
    (tmp_path / "kept-copy.pdf").write_bytes(copy_r1)
    cli = [sys.executable, str(ROOT / "scripts" / "register_cli.py"), "--register", str(reg_path)]
    out = subprocess.run(cli + ["list"], capture_output=True, text=True, timeout=120).stdout
    assert f"CAL/LW-9/{s0}/R1" in out and "WITHDRAWN" in out
    p = subprocess.run(cli + ["verify", str(tmp_path / "kept-copy.pdf")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 1 and "NOT VALID" in p.stdout and "withdrawn" in p.stdout
    cyc.write_bytes(good)                                            # the data restored
    p = smk(arch, res)
    assert p.returncode == 0, p.stderr[-3000:]
    new = json.loads((res / "LW-9" / s0 / "results.json").read_text())
    assert new["certificate_id"] == f"CAL/LW-9/{s0}/R2"
    assert new["supersedes"] == f"CAL/LW-9/{s0}/R1"
    with register.Register(reg_path) as r:
        assert r.verify_pdf(res / "LW-9" / s0 / "certificate.pdf")["ok"]
        assert r.get(f"CAL/LW-9/{s0}/R1")["superseded_by"] == f"CAL/LW-9/{s0}/R2"
        assert not r.verify_pdf(copy_r1)["ok"]
        assert [e["certificate_id"] for e in r.entries()] == [
            f"CAL/LW-9/{s0}/R1", f"CAL/LW-9/{s0}/R2", f"CAL/LW-9/{s1}/R1"]
