"""Lot discovery and lot.yaml validation (archive format v1).  Read-only."""
from __future__ import annotations

import datetime as _dt
import hashlib
import re
from pathlib import Path

import yaml

SERIAL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
SCHEMA_PATH = Path(__file__).resolve().parents[2] / "workflow" / "schemas" / "lot.schema.yaml"


class LotError(Exception):
    """The whole lot cannot be processed; ``reasons`` as in rejected.json."""

    def __init__(self, reasons):
        self.reasons = reasons
        super().__init__("; ".join(r["message"] for r in reasons))


def _normalise(obj):
    """YAML dates -> ISO strings, recursively (the schema speaks strings)."""
    if isinstance(obj, dict):
        return {k: _normalise(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_normalise(v) for v in obj]
    if isinstance(obj, (_dt.date, _dt.datetime)):
        return obj.isoformat()[:10]
    return obj


def safe_load_yaml(text, rel):
    """yaml.safe_load with errors turned into a LotError naming file and line."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        msg = str(e).splitlines()[0]
        if "python/" in str(e):
            msg = "YAML tag not allowed (only plain data is accepted): " + msg
        raise LotError([{"file": rel, "line": line, "message": f"lot.yaml unreadable: {msg}"}])


_SCHEMA = None


def lot_schema():
    global _SCHEMA
    if _SCHEMA is None:
        _SCHEMA = yaml.safe_load(SCHEMA_PATH.read_text())
    return _SCHEMA


def load_lot(lot_dir):
    """Read and validate ``lot_dir/lot.yaml``.

    Returns
    -------
    dict
        The metadata with dates as ISO strings, plus ``_sha256`` of the file.

    Raises
    ------
    LotError
        Unreadable YAML, schema violation, unknown format_version.
    """
    import jsonschema

    rel = "lot.yaml"
    raw = (Path(lot_dir) / "lot.yaml").read_bytes()
    meta = safe_load_yaml(raw.decode("utf-8", errors="replace"), rel)
    if not isinstance(meta, dict):
        raise LotError([{"file": rel, "line": None, "message": "lot.yaml is not a mapping"}])
    meta = _normalise(meta)
    if meta.get("format_version") != 1:
        raise LotError([{"file": rel, "line": None,
                         "message": f"unknown format_version {meta.get('format_version')!r} "
                                    "(this software reads archive format 1)"}])
    v = jsonschema.Draft202012Validator(lot_schema())
    errs = sorted(v.iter_errors(meta), key=lambda e: list(e.path))
    if errs:
        raise LotError([{"file": rel, "line": None,
                         "message": "lot.yaml: " + ("/".join(str(p) for p in e.path) or "top")
                                    + ": " + e.message} for e in errs[:10]])
    meta["_sha256"] = hashlib.sha256(raw).hexdigest()
    return meta


def serial_checks(meta, lot_dir):
    """Per-serial problems found from lot.yaml alone, and warnings for the summary.

    Returns
    -------
    (bad, warnings) : (dict serial -> list of reasons, list of str)
    """
    bad, warnings, seen = {}, [], set()
    for s in meta["serials"]:
        name = s["serial"]
        if not SERIAL_RE.match(name):
            bad.setdefault(name, []).append({"file": "lot.yaml", "line": None,
                                             "message": f"serial name {name!r} is not allowed "
                                                        "(letters, digits, . _ - only)"})
        elif name in seen:
            bad.setdefault(name, []).append({"file": "lot.yaml", "line": None,
                                             "message": f"serial {name} is listed twice"})
        seen.add(name)
    listed = {s["serial"] for s in meta["serials"]}
    for d in sorted(Path(lot_dir).iterdir()):
        if d.is_dir() and d.name not in listed and not d.name.startswith("."):
            warnings.append(f"data folder {d.name}/ is not listed in lot.yaml; not processed")
    return bad, warnings


def equipment_overdue(meta):
    """Reasons for equipment whose calibration was due before the test date."""
    out = []
    for e in meta["stand"]["equipment"]:
        if e["calibration_due"] < meta["test_date"]:
            out.append({"file": "lot.yaml", "line": None,
                        "message": f"{e['role']} {e['model']} s/n {e['serial']}: calibration "
                                   f"was due {e['calibration_due']}, before the test date "
                                   f"{meta['test_date']}; no certificate can be issued"})
    return out


def discover_lots(archive):
    """Lot folders of an archive: direct sub-folders holding lot.yaml, sorted."""
    return sorted(p.parent for p in Path(archive).glob("*/lot.yaml"))


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
