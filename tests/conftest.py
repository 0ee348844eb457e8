import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts"))
# test helpers (tests/_contracts.py) importable whatever pytest's import mode
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
