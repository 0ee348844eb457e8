"""Snakemake entry point of rule issue (thin: see accelcal.runner.issue_run).

The run's one writer of the register, then every lot's summary files.  A
fault is written with its traceback to the job's log before it is closed;
the job then exits non-zero and nothing of the transaction is kept.
"""
from accelcal.runner import issue_run, job_log

sm = snakemake  # noqa: F821 - injected by Snakemake's script directive
with job_log(sm.log[0]) as log:
    counts = issue_run(sm.params.archive, sm.params.results, list(sm.input.manifests),
                       dict(sm.config), sm.output.receipt)
    print(f"register: {counts}", file=log)
