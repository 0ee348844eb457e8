"""Clear Snakemake's lock when it is stale (left by a killed run).

Snakemake refuses to start while ``.snakemake/locks`` holds a lock; a run killed
by a signal or a power loss leaves one behind.  The lock is stale when no
Snakemake process has this checkout as its working directory: then it is
removed (``snakemake --unlock``) so that the next run completes.  Outputs are
written atomically and incomplete jobs are redone, so nothing half-written
survives.
"""
import os
import subprocess
import sys
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
# a run is `snakemake ...` or `python scripts/run_snakemake.py ...` (make run / make batch)
SNAKEMAKE_NAMES = ("snakemake", "run_snakemake.py")


def snakemake_running_here():
    """Whether a Snakemake run of this checkout is alive.

    Returns
    -------
    bool
        True when a snakemake (or run_snakemake.py) process runs in this checkout.
    """
    me = {os.getpid(), *(p.pid for p in psutil.Process().parents())}
    for p in psutil.process_iter(["pid", "cmdline", "cwd"]):
        try:
            cmd = p.info["cmdline"] or []
            if p.info["pid"] in me or not any(Path(c).name in SNAKEMAKE_NAMES for c in cmd[:3]):
                continue
            if p.info["cwd"] and Path(p.info["cwd"]).resolve() == ROOT:
                return True
        except (psutil.Error, OSError):
            continue
    return False


def main():
    """Clear a stale Snakemake lock when no snakemake runs in this checkout.

    Returns
    -------
    int
        Exit status.
    """
    locks = ROOT / ".snakemake" / "locks"
    if not locks.is_dir() or not any(locks.iterdir()):
        return 0
    if snakemake_running_here():
        print("snakemake is running in this checkout; lock kept", file=sys.stderr)
        return 0
    print("removing a stale Snakemake lock left by an interrupted run", file=sys.stderr)
    return subprocess.run([str(Path(sys.executable).parent / "snakemake"), "--unlock",
                           "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL).returncode


if __name__ == "__main__":
    sys.exit(main())
