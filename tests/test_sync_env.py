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
