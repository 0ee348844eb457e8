"""Snakemake's command line, ended as soon as the workflow is done.

``python scripts/run_snakemake.py ARGS`` is ``snakemake ARGS`` (same options,
same profiles, same exit status: the Makefile's ``run`` and ``batch`` and the
benchmark use it).  The only difference is at the very end.  Snakemake 9's
scheduler starts a ``threading.Timer`` of the job-rate limit's timespan
(``--max-jobs-per-timespan``, default 100/1s) after every round that submits
jobs, to wake itself up again; the timer thread is not a daemon, so after the
last job the interpreter waits up to that second for it before it exits
(measured: 1.0 s between the last job's end and the exit of a local run).
Once ``main`` has returned, the scheduler has stopped and the timers' only
action (releasing its semaphore) has no one left to wake: they are cancelled,
and the process exits at once, atexit handlers and logging shut-down included.

Nothing of Snakemake is changed at run time; the upstream fix to propose is in
docs/performance.md ("Snakemake's exit").
"""
import threading


def cancel_idle_timers():
    """Cancel every pending ``threading.Timer``; return how many were cancelled.

    Returns
    -------
    int
        Timers cancelled.
    """
    n = 0
    for t in threading.enumerate():
        if isinstance(t, threading.Timer) and not t.finished.is_set():
            t.cancel()
            n += 1
    return n


def main(argv=None):
    """Snakemake's command line, then the pending timers cancelled (the exit status is Snakemake's).

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    from snakemake.cli import main as snakemake_main

    try:
        snakemake_main(argv)
    finally:
        cancel_idle_timers()


if __name__ == "__main__":
    main()
