# accelcal is installed in the venv (pyproject.toml, `make test` installs it)
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

import pytest

# test helpers (tests/_contracts.py) importable whatever pytest's import mode
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _shared import corrupt_first_cycle, snakemake_cmd, tree_state  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
# what `make run` / `make batch` run: snakemake's command line, ended at once
RUN_SNAKEMAKE = [sys.executable, str(ROOT / "scripts" / "run_snakemake.py")]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": True}


def _scratch_in_memory(min_free=2 << 30):
    """Temporary files (pytest's tmp_path, tempfile, the Snakemake jobs of the tests) in
    /dev/shm when it is a writable RAM file system with ``min_free`` bytes free, unless
    TMPDIR is set (the user's choice wins). The suite creates and deletes some 10^5
    files and folders (the hostile archive's 1,200-deep nest among them): on ext4
    mounted with ``discard`` that is I/O wait, not CPU (test_bad_input with
    test_hostile_archive: 49 s wall on /tmp, 30 s in /dev/shm, the same CPU time)."""
    shm = pathlib.Path("/dev/shm")
    if os.environ.get("TMPDIR") or not shm.is_dir() or not os.access(shm, os.W_OK | os.X_OK):
        return
    if shutil.disk_usage(shm).free < min_free:
        return
    os.environ["TMPDIR"] = str(shm)
    tempfile.tempdir = None             # tempfile.gettempdir() reads TMPDIR again


def pytest_configure(config):
    _scratch_in_memory()
    # `make test` (the README's command, < 3 min on 2 cores) leaves these out; `make
    # test-slow` runs them and CI runs both (.ci/run): no assertion is dropped
    config.addinivalue_line("markers", "slow: long end-to-end case (make test-slow; CI runs it)")


@pytest.fixture(scope="session")
def shared_run(tmp_path_factory):
    """One Snakemake run (what `make batch` runs, with the production configuration: the
    suite's one end-to-end run of the adaptive Monte Carlo in the fast set) shared by the
    tests that only read its outputs (a run's fixed cost is most of a small test's time).

    The archive: LA-1 (2 serials, thermal ramp), LB-2 (1 serial, mount OA only, no ramp),
    LRO-1 (2 serials, the second with an unreadable line: rejected) and the odd folders of
    tests/test_issuance.py (:func:`_odd_lots`); it is read-only during the run (``chmod -R
    a-w``; as root that proves nothing, so every file's sha256 is compared before and
    after: ``archive_before`` / ``archive_after``). ``log``: the run's output.
    """
    from accelcal import simulate

    base = tmp_path_factory.mktemp("shared")
    arch, res = base / "archive", base / "results"
    truths = {"LA-1": simulate.write_lot(arch, "LA-1", n_serials=2, seed=21, stand=FAST_STAND),
              "LB-2": simulate.write_lot(arch, "LB-2", n_serials=1, seed=22,
                                         stand={**FAST_STAND, "mounts": ["OA"], "ramp": False})}
    ro = simulate.write_lot(arch, "LRO-1", n_serials=2, seed=41,
                            stand={**FAST_STAND, "ramp": False})
    good, bad = list(ro)
    corrupt_first_cycle(arch / "LRO-1", bad)
    _odd_lots(arch, simulate)
    before = tree_state(arch)
    subprocess.run(["chmod", "-R", "a-w", str(arch)], check=True)
    try:
        # the production configuration (the adaptive Monte Carlo): the real path, end to end
        p = subprocess.run(snakemake_cmd(arch, res, production=True, snakemake=RUN_SNAKEMAKE),
                           cwd=ROOT, capture_output=True, text=True, timeout=900)
    finally:
        subprocess.run(["chmod", "-R", "u+w", str(arch)], check=True)
    assert p.returncode == 0, p.stderr[-3000:]
    return {"base": base, "archive": arch, "results": res, "truths": truths,
            "readonly": {"lot": "LRO-1", "good": good, "bad": bad},
            "archive_before": before, "archive_after": tree_state(arch),
            "log": p.stdout + p.stderr}


def _odd_lots(arch, simulate):
    """Duplicate lot ids (LD-X in two folders), names Snakemake wildcards dislike (lot
    LQ-7 in ``Lot [7] {x} é``), a hidden snapshot and a hidden lot, a lot folder named like
    the register (LR-8 in ``register.sqlite``) and LS-9: small lots of one serial."""
    stand = {**FAST_STAND, "ramp": False}
    simulate.write_lot(arch, "LD-X", n_serials=1, seed=14, stand=stand)
    shutil.copytree(arch / "LD-X", arch / "LD-X (copy)")
    simulate.write_lot(arch, "LQ-7", n_serials=1, seed=15, stand=stand)
    os.rename(arch / "LQ-7", arch / "Lot [7] {x} é")
    shutil.copytree(arch / "Lot [7] {x} é", arch / ".snapshot" / "hourly.0")
    shutil.copytree(arch / "Lot [7] {x} é", arch / ".hidden-lot")
    simulate.write_lot(arch, "LR-8", n_serials=1, seed=16, stand=stand)
    os.rename(arch / "LR-8", arch / "register.sqlite")
    simulate.write_lot(arch, "LS-9", n_serials=1, seed=17, stand=stand)


@pytest.fixture(scope="session")
def shared_dry_run(shared_run):
    """A dry run on the shared run's archive and results, after it (nothing to be done)."""
    return subprocess.run(snakemake_cmd(shared_run["archive"], shared_run["results"],
                                        "--dry-run", production=True, snakemake=RUN_SNAKEMAKE),
                          cwd=ROOT, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="session")
def damaged_run():
    """One Snakemake run on damaged input, shared by tests/test_bad_input.py (``bad``: lots
    LBAD-1 and LOT-*) and tests/test_hostile_archive.py (``hostile``: LH-*); each module
    writes its lots (its ``build_lots``) and keeps its expected outcomes. The archive is
    read-only during the run; ``before``: every entry of it (the hostile module's
    ``tree_state``); ``elapsed``: the run's wall time, s.

    Outside pytest's numbered temporary folders: pytest's clean-up of old ones recurses and
    would fail on the 1,200-deep nest (in every later session of the machine); rm -rf
    (fts, iterative) removes it here.
    """
    import test_bad_input
    import test_hostile_archive

    base = pathlib.Path(tempfile.mkdtemp(prefix="accelcal-damaged-"))
    try:
        arch, res = base / "archive", base / "results"
        built = {"bad": test_bad_input.build_lots(base / "bad", arch),
                 "hostile": test_hostile_archive.build_lots(base / "hostile", arch)}
        before = test_hostile_archive.tree_state(arch)
        subprocess.run(["chmod", "-R", "a-w", str(arch)], check=True)
        t0 = time.monotonic()
        try:
            p = subprocess.run(snakemake_cmd(arch, res), cwd=ROOT, capture_output=True,
                               text=True, timeout=test_hostile_archive.RUN_TIMEOUT_S)
        finally:
            elapsed = time.monotonic() - t0
            subprocess.run(["chmod", "-R", "u+w", str(arch)], check=True)
        assert p.returncode == 0, p.stderr[-4000:]
        yield {"arch": arch, "res": res, "before": before, "elapsed": elapsed, **built}
    finally:
        subprocess.run(["rm", "-rf", "--", str(base)], check=False)
