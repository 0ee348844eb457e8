"""Snakemake entry point of rule calibrate_batch (thin: see accelcal.runner.run_batch).

The job's log gets every line of the run and, on a fault, the traceback
(written before the log is closed); the job then exits non-zero.
"""
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accelcal.runner import atomic_write, job_log, json_bytes, run_batch  # noqa: E402

sm = snakemake  # noqa: F821
progress_path = Path(sm.params.progress)


def run_total():
    """Serials of the whole run (first line of the progress file, written at start)."""
    try:
        with open(progress_path, "rb") as f:
            return int(f.readline().split()[1])
    except (OSError, ValueError, IndexError):
        return None


N_RUN = run_total()
EVERY = max(1, (N_RUN or 0) // 20)


def progress(i, n, name, status, skipped):
    """Count on the terminal: serials done by every batch job of this run."""
    fd = os.open(progress_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, f"{name}\n".encode())
    finally:
        os.close(fd)
    done = max(0, progress_path.read_bytes().count(b"\n") - 1)   # less the "total" line
    if done % EVERY == 0 or i == n:
        total = f"/{N_RUN}" if N_RUN else ""
        print(f"[accelcal] {done}{total} serials done in this run", file=sys.__stderr__,
              flush=True)


with job_log(sm.log[0]) as log:
    manifest = run_batch(sm.params.groups, dict(sm.config), sm.params.results,
                         progress=progress, log=log)
    atomic_write(sm.output[0], json_bytes(manifest))
