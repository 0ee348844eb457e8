# accelcal is installed in the venv (pyproject.toml, `make test` installs it)
import pathlib
import sys

# test helpers (tests/_contracts.py) importable whatever pytest's import mode
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))


def pytest_configure(config):
    # `make test` (the README's command, < 3 min on 2 cores) leaves these out; `make
    # test-slow` runs them and CI runs both (.ci/run): no assertion is dropped
    config.addinivalue_line("markers", "slow: long end-to-end case (make test-slow; CI runs it)")
