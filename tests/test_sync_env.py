"""scripts/sync_env.py: the venv is exactly requirements.txt."""

import pytest
from _scripts import load_script


def test_this_environment_is_exactly_the_pins():
    """What the tests run on is what requirements.txt pins: no package more, none other."""
    se = load_script("sync_env")
    wrong, extra = se.differences(se.read_pins(), se.installed())
    assert wrong == [] and extra == []


def test_differences_name_missing_other_and_unpinned_distributions():
    se = load_script("sync_env")
    pins = {"numpy": "2.0.0", "pandas": "3.1.2", "scipy": "1.0"}
    have = {"numpy": "2.0.0", "pandas": "3.1.1", "pyarrow": "26.0.1", "pip": "25",
            "accelcal": "0.1.0"}
    wrong, extra = se.differences(pins, have)
    assert wrong == [("pandas", "3.1.2", "3.1.1"), ("scipy", "1.0", None)]
    assert extra == ["pyarrow"]


def test_pins_are_read_normalized_and_a_loose_line_is_refused_with_its_line(tmp_path):
    se = load_script("sync_env")
    req = tmp_path / "requirements.txt"
    req.write_text("# header\nAllanTools==2024.6\nsnakemake_executor_plugin_slurm==2.0.0  # c\n\n")
    assert se.read_pins(req) == {"allantools": "2024.6",
                                 "snakemake-executor-plugin-slurm": "2.0.0"}
    req.write_text("numpy==2.0.0\npandas>=3\n")
    with pytest.raises(SystemExit, match=r"requirements.txt:2: not an exact pin"):
        se.read_pins(req)


def test_an_interpreter_other_than_the_project_venv_is_refused(tmp_path):
    se = load_script("sync_env")
    venv = se.ROOT / ".venv"
    assert se.foreign_interpreter(str(venv), "/usr") is None
    assert "not a virtual environment" in se.foreign_interpreter("/usr", "/usr")
    assert "not this project's venv" in se.foreign_interpreter(str(tmp_path / "other"), "/usr")


def test_run_by_another_python_it_changes_nothing_and_says_why(tmp_path):
    """The system Python (not a venv) and another venv: exit 2 before any pip call."""
    import subprocess
    import sys

    se = load_script("sync_env")
    base = getattr(sys, "_base_executable", None) or "/usr/bin/python3"
    other = tmp_path / "other-venv"
    subprocess.run([base, "-m", "venv", "--without-pip", str(other)], check=True, timeout=120)
    for py in (base, str(other / "bin" / "python")):
        before = subprocess.run([py, "-c", "import importlib.metadata as m; print(sorted("
                                 "d.metadata['Name'] for d in m.distributions()))"],
                                capture_output=True, text=True, timeout=60).stdout
        p = subprocess.run([py, str(se.ROOT / "scripts" / "sync_env.py")], capture_output=True,
                           text=True, timeout=120)
        assert p.returncode == 2 and "refusing to touch" in p.stderr, p.stderr
        assert "uninstalling" not in p.stderr
        after = subprocess.run([py, "-c", "import importlib.metadata as m; print(sorted("
                                "d.metadata['Name'] for d in m.distributions()))"],
                               capture_output=True, text=True, timeout=60).stdout
        assert before == after
