"""Snakemake entry point of rule lot_summary (thin: see accelcal.runner)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accelcal.runner import lot_summary  # noqa: E402

with open(snakemake.log[0], "w") as log:  # noqa: F821
    sys.stderr = log
    lot_summary(snakemake.params.lot_dir, snakemake.params.out_dir,  # noqa: F821
                list(snakemake.input.statuses), dict(snakemake.config))  # noqa: F821
