"""A lock left by a killed run does not stop the next run (scripts/unlock_stale.py).

The script works on the checkout it lies in (its ``ROOT``): the tests copy it into a
temporary checkout of their own (a one-rule Snakefile), so the real checkout's
``.snakemake/locks`` is never touched and a real run in the checkout cannot change
the outcome.
"""
import shutil
import subprocess
import sys

import pytest
from _scripts import SCRIPTS


@pytest.fixture
def checkout(tmp_path):
    """A minimal checkout: scripts/unlock_stale.py, a Snakefile, a stale input lock."""
    root = tmp_path / "checkout"
    (root / "scripts").mkdir(parents=True)
    shutil.copy2(SCRIPTS / "unlock_stale.py", root / "scripts" / "unlock_stale.py")
    (root / "Snakefile").write_text('rule all:\n    input: []\n')
    locks = root / ".snakemake" / "locks"
    locks.mkdir(parents=True)
    fake = locks / "0.input.lock"
    fake.write_text(str(tmp_path / "some-input") + "\n")
    return root, fake


def unlock(root):
    return subprocess.run([sys.executable, str(root / "scripts" / "unlock_stale.py")],
                          cwd=root, capture_output=True, text=True, timeout=120)


def fake_run(tmp_path, name, cwd):
    """A process whose command line names ``name`` (snakemake / run_snakemake.py), in ``cwd``."""
    script = tmp_path / name
    script.write_text("import time; time.sleep(60)\n")
    return subprocess.Popen([sys.executable, str(script)], cwd=cwd)


def test_stale_lock_is_removed(checkout, tmp_path):
    root, fake = checkout
    # a run in another folder is not a run of this checkout: the lock is still stale
    other = fake_run(tmp_path, "snakemake", tmp_path)
    try:
        p = unlock(root)
    finally:
        other.kill()
        other.wait()
    assert p.returncode == 0, p.stderr
    assert "stale" in p.stderr
    assert not fake.exists()


def test_no_lock_nothing_said(checkout):
    root, fake = checkout
    fake.unlink()
    p = unlock(root)
    assert p.returncode == 0 and p.stderr == ""


# `snakemake ...` and `python scripts/run_snakemake.py ...` (make run / batch)
@pytest.mark.parametrize("name", ["snakemake", "run_snakemake.py"])
def test_live_lock_is_kept(checkout, tmp_path, name):
    root, fake = checkout
    live = fake_run(tmp_path, name, root)
    try:
        p = unlock(root)
    finally:
        live.kill()
        live.wait()
    assert p.returncode == 0, p.stderr
    assert "lock kept" in p.stderr, name
    assert fake.exists()
