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


def spec_schema_with_additions(name):
    """The schema ``name`` with the documented additions after version 1 applied.

    ``results-format.md`` ("Additions after version 1") adds the conformity
    verdict ``not assessed``, which the version-1 ``results.schema.json`` does not
    list yet.  Ordinary serials are checked against the plain schema
    (:func:`spec_schema`); a serial with a characteristic that could not be
    assessed is checked against this one (docs/certificates.md, contract choices).
    """
    schema = spec_schema(name)
    if name == "results.schema.json":
        verdict = schema["properties"]["conformity"]["items"]["properties"]["verdict"]
        if "not assessed" not in verdict["enum"]:
            verdict["enum"] = [*verdict["enum"], "not assessed"]
    return schema


def assert_reasons(got, expected):
    """``got`` (rejected.json reasons of one serial) holds every expected (file, line, text)
    and blames no other file: nothing else was wrong with the serial."""
    for file, line, text in expected:
        assert any(r["file"] == file and r["line"] == line and text in r["message"]
                   for r in got), f"missing reason {(file, line, text)} in {got}"
    assert {r["file"] for r in got} == {f for f, _, _ in expected}, got
