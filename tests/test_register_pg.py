"""One PostgreSQL register under real pipeline runs (issue 27): runs at once, faults.

Every case runs Snakemake itself (the product's command), several at once where
the case is concurrency, against the server of scripts/pg-test-server.sh
(tests/_pgserver.py).  Long: `make test-slow` (CI runs it).
"""
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import _pgserver
import psycopg
import pytest
import yaml
from _shared import snakemake_cmd

from accelcal import simulate
from accelcal.issuance import register, register_db

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}

pytestmark = pytest.mark.slow


def password():
    """The test role's password (the server script's pgpass line)."""
    return Path(_pgserver.server()["PGTEST_PASSFILE"]).read_text().split(":")[-1].strip()


def env_with_password(pw):
    """The environment of a run given its password in PGPASSWORD (no pgpass file)."""
    env = {k: v for k, v in os.environ.items() if k != "PGPASSFILE"}
    return {**env, "PGPASSWORD": pw}


def start(tmp_path, arch, res, url, env=None):
    """Start one pipeline run on register ``url``; returns the Popen (output in res.log)."""
    cfg = tmp_path / f"{res.name}.yaml"
    cfg.write_text(yaml.safe_dump({"register": {"enabled": True, "path": url}}))
    log = open(tmp_path / f"{res.name}.log", "w")
    return subprocess.Popen(snakemake_cmd(arch, res, cores=1, configfiles=[cfg]),
                            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)


def finish(procs, timeout=900):
    t0 = time.time()
    for p in procs:
        p.wait(timeout=max(1, timeout - (time.time() - t0)))
    return [p.returncode for p in procs]


def log_of(tmp_path, res):
    return (tmp_path / f"{res.name}.log").read_text()


def receipt_counts(res):
    return json.loads((res / ".accelcal" / "issued.json").read_text())["register"]


def bump(lot_dir, serial, digit):
    """Change one voltage reading of ``serial`` (its last digit to ``digit``): new data."""
    p = lot_dir / serial / "tumble" / "OA" / "T+20" / "cycle1.csv"
    lines = p.read_text().splitlines()
    for i, ln in enumerate(lines):
        parts = ln.split(",")
        if len(parts) == 5 and parts[1] == "1" and parts[2] == "FS":
            parts[3] = parts[3][:-1] + (digit if parts[3][-1] != digit else "0")
            lines[i] = ",".join(parts)
            break
    p.write_text("\n".join(lines) + "\n")


def every_file_under(root):
    return [p for p in Path(root).rglob("*") if p.is_file()]


def test_runs_at_once_on_one_register_lose_nothing_and_issue_nothing_twice(tmp_path):
    url = _pgserver.fresh_url()
    pw = password()
    env = env_with_password(pw)
    a, b = tmp_path / "arch-a", tmp_path / "arch-b"
    sa = sorted(simulate.write_lot(a, "LA-1", n_serials=2, seed=31, stand=FAST_STAND))
    sb = sorted(simulate.write_lot(b, "LB-1", n_serials=2, seed=32, stand=FAST_STAND))
    ra1, ra2, rb = tmp_path / "res-a1", tmp_path / "res-a2", tmp_path / "res-b"
    # wave 1: two archives, and one of them into two results folders, all at once
    procs = [start(tmp_path, a, ra1, url, env), start(tmp_path, b, rb, url, env),
             start(tmp_path, a, ra2, url, env)]
    assert finish(procs) == [0, 0, 0], [log_of(tmp_path, r)[-3000:] for r in (ra1, rb, ra2)]
    with register.Register(url) as reg:
        rows = reg.entries()
        assert [(e["lot"], e["serial"], e["revision"]) for e in rows] == \
            [("LA-1", s, 1) for s in sa] + [("LB-1", s, 1) for s in sb]
        assert all(e["superseded_by"] is None for e in rows)
    # the same archive in another results folder: the same certificates, entered once;
    # the other run found them registered (a re-verification), not a new revision
    c1, c2 = receipt_counts(ra1), receipt_counts(ra2)
    assert sorted([c1["issued"], c2["issued"]]) == [0, 2]
    assert sorted([c1["unchanged"], c2["unchanged"]]) == [0, 2]
    for s in sa:
        assert (ra1 / "LA-1" / s / "certificate.pdf").read_bytes() == \
            (ra2 / "LA-1" / s / "certificate.pdf").read_bytes()

    # wave 2: new data for one serial, the archive run into both folders at once: R2 once
    bump(a / "LA-1", sa[0], "7")
    assert finish([start(tmp_path, a, ra1, url, env), start(tmp_path, a, ra2, url, env)]) \
        == [0, 0]
    with register.Register(url) as reg:
        revs = reg.entries(lot="LA-1", serial=sa[0])
        assert [e["revision"] for e in revs] == [1, 2]
        assert revs[0]["superseded_by"] == revs[1]["certificate_id"]
    assert sorted([receipt_counts(ra1)["issued"], receipt_counts(ra2)["issued"]]) == [0, 1]

    # wave 3: two different new statements of that serial at once (two archives): each
    # becomes its own revision, or the later writer fails loudly and its rerun issues it
    c, d = tmp_path / "arch-c", tmp_path / "arch-d"
    shutil.copytree(a, c)
    shutil.copytree(a, d)
    bump(c / "LA-1", sa[0], "3")
    bump(d / "LA-1", sa[0], "5")
    rc, rd = tmp_path / "res-c", tmp_path / "res-d"
    codes = finish([start(tmp_path, c, rc, url, env), start(tmp_path, d, rd, url, env)])
    assert codes.count(0) >= 1
    for code, arch, res in zip(codes, (c, d), (rc, rd)):
        if code != 0:
            assert "already registered with other content" in log_of(tmp_path, res)
            assert finish([start(tmp_path, arch, res, url, env)]) == [0], \
                log_of(tmp_path, res)[-3000:]
    with register.Register(url) as reg:
        revs = reg.entries(lot="LA-1", serial=sa[0])
        assert [e["revision"] for e in revs] == [1, 2, 3, 4]
        assert [e["superseded_by"] for e in revs[:3]] == [e["certificate_id"] for e in revs[1:]]
        assert len({e["content_sha256"] for e in revs}) == 4
        for res in (rc, rd):   # each run's certificate is a registered, current revision
            cid = json.loads((res / "LA-1" / sa[0] / "results.json").read_text())[
                "certificate_id"]
            assert cid in {e["certificate_id"] for e in revs[2:]}
    # the password never reaches a log, an output or a message
    for res in (ra1, ra2, rb, rc, rd):
        assert pw not in log_of(tmp_path, res)
        for f in every_file_under(res):
            assert pw.encode() not in f.read_bytes(), f


def waiting_backend(url, timeout=600):
    """PID of the register connection of ``url``'s database waiting for a lock."""
    dbname = register_db.parse_location(url)[1].split("/")[3].split("?")[0]
    t0 = time.time()
    while time.time() - t0 < timeout:
        rows = _pgserver.admin(
            "SELECT pid FROM pg_stat_activity WHERE application_name = 'accelcal-register' "
            f"AND datname = '{dbname}' AND wait_event_type = 'Lock'")
        if rows:
            return rows[0][0]
        time.sleep(0.2)
    raise AssertionError("the issue job never waited for the held lock")


def test_a_connection_dropped_in_the_middle_of_the_issue_job(tmp_path):
    """The issue job has entered the first certificate of the run and waits for the lock
    of the second (held here) when the server drops its connection: the job fails with a
    clear message, nothing of the run is in the register, the next run enters it all."""
    url = _pgserver.fresh_url()
    arch, res = tmp_path / "arch", tmp_path / "res"
    serials = sorted(simulate.write_lot(arch, "LD-1", n_serials=3, seed=41, stand=FAST_STAND))
    holder = psycopg.connect(url, autocommit=True)
    holder.execute("BEGIN")
    holder.execute("SELECT pg_advisory_xact_lock(%s, %s)", register_db.lock_keys(
        "LD-1", serials[1]))
    p = start(tmp_path, arch, res, url)
    pid = waiting_backend(url)
    _pgserver.admin(f"SELECT pg_terminate_backend({pid})")
    holder.execute("ROLLBACK")
    holder.close()
    assert finish([p]) != [0]
    issue_log = (res / ".accelcal" / "logs" / "issue.log").read_text()
    assert "the transaction failed and was rolled back" in issue_log, issue_log[-3000:]
    assert "nothing of it is entered" in issue_log
    with register.Register(url) as reg:
        assert reg.entries() == []
    assert not (res / ".accelcal" / "issued.json").exists()
    assert finish([start(tmp_path, arch, res, url)]) == [0], log_of(tmp_path, res)[-3000:]
    with register.Register(url) as reg:
        assert [e["serial"] for e in reg.entries()] == serials
    pdfs = [str(res / "LD-1" / s / "certificate.pdf") for s in serials]
    v = subprocess.run([sys.executable, str(ROOT / "scripts" / "register_cli.py"),
                        "--register", url, "verify", *pdfs], capture_output=True, text=True,
                       timeout=300)
    assert v.returncode == 0 and v.stdout.count(": VALID") == 3, v.stdout + v.stderr


def test_server_down_and_wrong_password_fail_the_run_before_any_job(tmp_path):
    url = _pgserver.fresh_url()
    arch = tmp_path / "arch"
    simulate.write_lot(arch, "LW-1", n_serials=1, seed=42, stand=FAST_STAND)
    down = f"postgresql://accelcal@/register?host={tmp_path / 'nosocket'}"
    (tmp_path / "nosocket").mkdir()
    bad_pw = "wrong-pw-c0ffee"
    r1, r2 = tmp_path / "res-down", tmp_path / "res-pw"
    codes = finish([start(tmp_path, arch, r1, down),
                    start(tmp_path, arch, r2, url, env_with_password(bad_pw))])
    assert codes[0] != 0 and codes[1] != 0
    assert "cannot connect to the register" in log_of(tmp_path, r1)
    out = log_of(tmp_path, r2)
    assert "password authentication failed" in out and bad_pw not in out
    for res in (r1, r2):     # nothing processed, nothing issued
        assert not list(res.rglob("certificate.pdf"))
    with register.Register(url) as reg:
        assert reg.entries() == []
