"""The PostgreSQL server of the register tests: scripts/pg-test-server.sh, once per process.

``.ci/run`` starts one with the project's script and exports its ``PGTEST_*``
variables; otherwise the first test that needs it starts one into a temporary
folder (root: the script installs Debian's postgresql if missing) and stops it by
PID when the test process exits.  Each test gets a database of its own
(:func:`fresh_url`).  Without root and without a server the PostgreSQL cases are
skipped, except under CI (CI=true), where that is a failure.
"""
import atexit
import itertools
import os
import subprocess
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "pg-test-server.sh"
_STATE = {}
_COUNT = itertools.count()


def _start():
    d = Path(tempfile.mkdtemp(prefix="al15-pgtest-"))
    d.rmdir()   # the script makes it, owned by postgres
    p = subprocess.run(["bash", str(SCRIPT), "start", str(d)], capture_output=True,
                       text=True, timeout=600)
    if p.returncode != 0:
        raise RuntimeError(f"pg-test-server.sh start failed:\n{p.stderr}")
    env = dict(line.split("=", 1) for line in p.stdout.splitlines() if "=" in line)
    atexit.register(subprocess.run, ["bash", str(SCRIPT), "stop", str(d)],
                    capture_output=True, timeout=120)
    return {**env, "PGTEST_DIR": str(d)}


def server():
    """The server's ``PGTEST_*`` settings (started on first use); PGPASSFILE exported."""
    if not _STATE:
        if os.environ.get("PGTEST_URL"):
            _STATE.update({k: v for k, v in os.environ.items() if k.startswith("PGTEST_")})
        elif os.geteuid() != 0 and os.environ.get("CI") != "true":
            pytest.skip("no PostgreSQL test server (PGTEST_URL unset) and not root to "
                        "start one with scripts/pg-test-server.sh")
        else:
            _STATE.update(_start())
    os.environ["PGPASSFILE"] = _STATE["PGTEST_PASSFILE"]
    os.environ.pop("PGPASSWORD", None)
    return _STATE


def admin(sql):
    """Run ``sql`` as the server's superuser (autocommit)."""
    import psycopg

    with psycopg.connect(server()["PGTEST_ADMIN_URL"], autocommit=True) as db:
        cur = db.execute(sql)
        return cur.fetchall() if cur.description else None


def fresh_url():
    """URL of a new empty database owned by the test role (no password in it)."""
    s = server()
    name = f"t{os.getpid()}_{next(_COUNT)}"
    admin(f"CREATE DATABASE {name} OWNER accelcal")
    return s["PGTEST_URL"].replace("/register?", f"/{name}?")
