"""Snakemake entry point of rule issue (thin: accelcal.run.issue_job, accelcal.issuance.trends).

The run's one writer of the register, then every lot's summary files, then the
trends across lots from those summaries.  A fault is written with its traceback
to the job's log before it is closed; the job then exits non-zero, nothing of the
register's transaction is kept, and Snakemake removes the receipt and the trends
files, so the next run redoes the job.
"""
from accelcal.issuance.trends import write_trends
from accelcal.run.issue_job import issue_run
from accelcal.run.job_files import atomic_write, job_log

sm = snakemake  # noqa: F821 - injected by Snakemake's script directive
with job_log(sm.log[0]) as log:
    counts = issue_run(sm.params.archive, sm.params.results, list(sm.input.manifests),
                       dict(sm.config), sm.output.receipt)
    print(f"register: {counts}", file=log)
    write_trends(list(sm.params.summaries), dict(sm.params.test_dates), sm.output.trends_csv,
                 sm.output.trends_html, dict(sm.params.trends),
                 dict(sm.config).get("laboratory", {}), write=atomic_write)
    print("trends: written", file=log)
