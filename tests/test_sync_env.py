"""scripts/sync_env.py: the venv is exactly requirements.txt."""
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("sync_env", ROOT / "scripts" / "sync_env.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_this_environment_is_exactly_the_pins():
    """What the tests run on is what requirements.txt pins: no package more, none other."""
    se = _module()
    wrong, extra = se.differences(se.read_pins(), se.installed())
    assert wrong == [] and extra == []


def test_differences_name_missing_other_and_unpinned_distributions():
    se = _module()
    pins = {"numpy": "2.0.0", "pandas": "3.1.2", "scipy": "1.0"}
    have = {"numpy": "2.0.0", "pandas": "3.1.1", "pyarrow": "26.0.1", "pip": "25",
            "accelcal": "0.1.0"}
    wrong, extra = se.differences(pins, have)
    assert wrong == [("pandas", "3.1.2", "3.1.1"), ("scipy", "1.0", None)]
    assert extra == ["pyarrow"]


def test_pins_are_read_normalized_and_a_loose_line_is_refused_with_its_line(tmp_path):
    se = _module()
    req = tmp_path / "requirements.txt"
    req.write_text("# header\nAllanTools==2024.6\nsnakemake_executor_plugin_slurm==2.0.0  # c\n\n")
    assert se.read_pins(req) == {"allantools": "2024.6",
                                 "snakemake-executor-plugin-slurm": "2.0.0"}
    req.write_text("numpy==2.0.0\npandas>=3\n")
    with pytest.raises(SystemExit, match=r"requirements.txt:2: not an exact pin"):
        se.read_pins(req)
