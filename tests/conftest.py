# accelcal is installed in the venv (pyproject.toml, `make test` installs it)
import pathlib
import subprocess
import sys

import pytest

# test helpers (tests/_contracts.py) importable whatever pytest's import mode
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _shared import corrupt_first_cycle, snakemake_cmd, tree_state  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
# what `make run` / `make batch` run: snakemake's command line, ended at once
RUN_SNAKEMAKE = [sys.executable, str(ROOT / "scripts" / "run_snakemake.py")]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": True}


def pytest_configure(config):
    # `make test` (the README's command, < 3 min on 2 cores) leaves these out; `make
    # test-slow` runs them and CI runs both (.ci/run): no assertion is dropped
    config.addinivalue_line("markers", "slow: long end-to-end case (make test-slow; CI runs it)")


@pytest.fixture(scope="session")
def shared_run(tmp_path_factory):
    """One Snakemake run (what `make batch` runs, with the production configuration: the
    suite's one end-to-end run of the adaptive Monte Carlo in the fast set) shared by the
    tests that only read its outputs (a run's fixed cost is most of a small test's time).

    The archive: LA-1 (2 serials, thermal ramp), LB-2 (1 serial, mount OA only, no ramp)
    and LRO-1 (2 serials, the second with an unreadable line: rejected); it is read-only
    during the run (``chmod -R a-w``; as root that proves nothing, so every file's sha256
    is compared before and after: ``archive_before`` / ``archive_after``).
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
            "archive_before": before, "archive_after": tree_state(arch)}
