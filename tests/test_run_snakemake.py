"""scripts/run_snakemake.py: snakemake's command line, without the wait at exit."""
import subprocess
import sys
import threading

from _scripts import SCRIPTS, load_script

WRAPPER = SCRIPTS / "run_snakemake.py"


def test_pending_timers_are_cancelled_and_never_fire():
    fired = []
    t = threading.Timer(600, lambda: fired.append(1))
    t.start()
    try:
        assert load_script("run_snakemake").cancel_idle_timers() >= 1
        t.join(timeout=10)
        assert not t.is_alive()
        assert fired == []
    finally:
        t.cancel()


def test_a_run_ends_without_waiting_for_the_schedulers_timer(tmp_path):
    """With a one-hour job-rate timespan, plain snakemake would wait an hour at exit
    for its scheduler's timer; the wrapper ends as soon as the workflow is done."""
    (tmp_path / "Snakefile").write_text(
        'rule all:\n    input: "out.txt"\n\n'
        'rule make:\n    output: "out.txt"\n    shell: "echo done > {output}"\n')
    p = subprocess.run([sys.executable, str(WRAPPER), "--cores", "1", "--quiet",
                        "--max-jobs-per-timespan", "100/1h"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "out.txt").read_text() == "done\n"


def test_exit_status_is_snakemakes(tmp_path):
    (tmp_path / "Snakefile").write_text(
        'rule all:\n    input: "out.txt"\n\n'
        'rule make:\n    output: "out.txt"\n    shell: "exit 3"\n')
    p = subprocess.run([sys.executable, str(WRAPPER), "--cores", "1", "--quiet"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1
    assert "did not complete successfully" in p.stderr
    p = subprocess.run([sys.executable, str(WRAPPER), "--no-such-option"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode != 0
    assert "no-such-option" in p.stderr
