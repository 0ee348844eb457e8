"""Snakemake entry point of rule calibrate_chunk (thin: see accelcal.runner)."""
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accelcal.runner import run_chunk  # noqa: E402

sm = snakemake  # noqa: F821
serials = [s["serial"] for s in sm.params.serials]
progress_path = Path(sm.params.progress)


def lot_size():
    import yaml

    try:
        meta = yaml.safe_load((Path(sm.params.lot_dir) / "lot.yaml").read_text())
        return len({s["serial"] for s in meta["serials"]})
    except Exception:
        return None


N_LOT = lot_size()
EVERY = max(1, (N_LOT or 0) // 20)


def progress(i, n, name, status, skipped):
    """Per-lot count on the terminal: serials done by every chunk job of this run."""
    progress_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(progress_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, f"{name}\n".encode())
    finally:
        os.close(fd)
    done = progress_path.read_bytes().count(b"\n")
    if done % EVERY == 0 or i == n:
        total = f"/{N_LOT}" if N_LOT else ""
        print(f"[{Path(sm.params.out_dir).name}] {done}{total} serials done in this run",
              file=sys.__stderr__, flush=True)


with open(sm.log[0], "w") as log:
    sys.stderr = log
    run_chunk(sm.params.lot_dir, sm.params.out_dir, serials, dict(sm.config), sm.output[0],
              progress=progress)
