"""Snakemake entry point of rule calibrate_batch (thin: see accelcal.run.batch_job.run_batch).

Opens with the job's log: it gets every line of the run and, on a fault, the
traceback (written before the log is closed); the job then exits non-zero.
"""
import os
import sys
from pathlib import Path

from accelcal.run.batch_job import run_batch
from accelcal.run.job_files import atomic_write, job_log, json_bytes

sm = snakemake  # noqa: F821 - injected by Snakemake's script directive


def run_total(progress_path):
    """Serials of the whole run (first line of the progress file, written at start)."""
    try:
        with open(progress_path, "rb") as f:
            return int(f.readline().split()[1])
    except (OSError, ValueError, IndexError):
        return None


def counter(progress_path):
    """progress(i, n, name, status, skipped): count on the terminal, every batch job's serials."""
    n_run = run_total(progress_path)
    every = max(1, (n_run or 0) // 20)

    def progress(i, n, name, _status, _skipped):
        fd = os.open(progress_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, f"{name}\n".encode())
        finally:
            os.close(fd)
        done = max(0, progress_path.read_bytes().count(b"\n") - 1)   # less the "total" line
        if done % every == 0 or i == n:
            total = f"/{n_run}" if n_run else ""
            print(f"[accelcal] {done}{total} serials done in this run", file=sys.__stderr__,
                  flush=True)

    return progress


with job_log(sm.log[0]) as log:
    manifest = run_batch(sm.params.groups, dict(sm.config), sm.params.results,
                         progress=counter(Path(sm.params.progress)), log=log)
    atomic_write(sm.output[0], json_bytes(manifest))
