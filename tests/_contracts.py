"""The fixed output contracts (JSON Schemas) for the tests.

The shared copy beside the repository (../shared/spec) is preferred; the copy
vendored in docs/spec is the fallback for a checkout without it.
"""
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC_DIRS = (ROOT.parent / "shared" / "spec", ROOT / "docs" / "spec")


def spec_schema(name):
    """The schema ``name`` (e.g. results.schema.json) as a dict."""
    for base in SPEC_DIRS:
        if (base / name).exists():
            return json.loads((base / name).read_text())
    raise FileNotFoundError(name)
