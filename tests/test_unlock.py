"""A lock left by a killed run does not stop the next run (scripts/unlock_stale.py)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_stale_lock_is_removed_and_live_lock_kept(tmp_path):
    locks = ROOT / ".snakemake" / "locks"
    locks.mkdir(parents=True, exist_ok=True)
    fake = locks / "0.input.lock"
    fake.write_text(str(tmp_path / "some-input") + "\n")
    try:
        p = subprocess.run([sys.executable, str(ROOT / "scripts" / "unlock_stale.py")],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        assert "stale" in p.stderr
        assert not fake.exists()
        # a lock with a snakemake process running here is kept
        locks.mkdir(parents=True, exist_ok=True)
        fake.write_text("x\n")
        # `snakemake ...` and `python scripts/run_snakemake.py ...` (make run / batch)
        for name in ("snakemake", "run_snakemake.py"):
            fake_smk = tmp_path / name
            fake_smk.write_text("import time; time.sleep(30)\n")
            live = subprocess.Popen([sys.executable, str(fake_smk)], cwd=ROOT)
            try:
                p = subprocess.run([sys.executable, str(ROOT / "scripts" / "unlock_stale.py")],
                                   cwd=ROOT, capture_output=True, text=True, timeout=120)
                assert p.returncode == 0
                assert "lock kept" in p.stderr, name
                assert fake.exists()
            finally:
                live.kill()
                live.wait()
    finally:
        fake.unlink(missing_ok=True)
