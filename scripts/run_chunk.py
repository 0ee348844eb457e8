"""Snakemake entry point of rule calibrate_chunk (thin: see accelcal.runner)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accelcal.runner import run_chunk  # noqa: E402

with open(snakemake.log[0], "w") as log:  # noqa: F821
    sys.stderr = log
    run_chunk(snakemake.params.lot_dir, snakemake.params.out_dir,  # noqa: F821
              [s["serial"] for s in snakemake.params.serials],  # noqa: F821
              dict(snakemake.config), snakemake.output[0])  # noqa: F821
