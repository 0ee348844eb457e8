"""Snakemake entry point of rule trends (thin: see accelcal.trends)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accelcal.runner import job_log  # noqa: E402
from accelcal.trends import write_trends  # noqa: E402

sm = snakemake  # noqa: F821
with job_log(sm.log[0]):
    write_trends(list(sm.params.summaries), dict(sm.params.test_dates), sm.output.csv,
                 sm.output.html, dict(sm.params.settings),
                 dict(sm.config).get("laboratory", {}))
