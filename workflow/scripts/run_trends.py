"""Snakemake entry point of rule trends (thin: see accelcal.trends)."""
from accelcal.runner import job_log
from accelcal.trends import write_trends

sm = snakemake  # noqa: F821 - injected by Snakemake's script directive
with job_log(sm.log[0]):
    write_trends(list(sm.params.summaries), dict(sm.params.test_dates), sm.output.csv,
                 sm.output.html, dict(sm.params.settings),
                 dict(sm.config).get("laboratory", {}))
