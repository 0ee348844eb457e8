"""Lot discovery and lot.yaml validation (archive format v1).  Read-only.

* YAML is read with a safe loader only (no Python tags), which also refuses
  anchors/aliases (no "billion laughs") and duplicate keys (a second
  ``serials:`` would silently replace the first otherwise).
* The metadata is validated against ``workflow/schemas/lot.schema.yaml``;
  every error names the line of lot.yaml it concerns.
* Serial names are checked against ``[A-Za-z0-9][A-Za-z0-9._-]*`` before any
  is used as a path.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import re
from pathlib import Path

import yaml

#: Allowed serial (and lot) names; \\A..\\Z so that a trailing newline does not match.
SERIAL_RE = re.compile(r"\A[A-Za-z0-9][A-Za-z0-9._-]*\Z")
SCHEMA_PATH = Path(__file__).resolve().parents[2] / "workflow" / "schemas" / "lot.schema.yaml"
SUPPORTED_FORMAT_VERSIONS = (1,)


class LotError(Exception):
    """The whole lot cannot be processed; ``reasons`` as in rejected.json."""

    def __init__(self, reasons):
        self.reasons = reasons
        super().__init__("; ".join(r["message"] for r in reasons))


def _r(line, message, file="lot.yaml"):
    return {"file": file, "line": line, "message": message}


class StrictSafeLoader(yaml.SafeLoader):
    """yaml.SafeLoader that also refuses aliases and duplicate mapping keys."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.events.AliasEvent):
            ev = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"YAML aliases (*{ev.anchor}) are not allowed in lot.yaml",
                ev.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                continue  # the base class reports unhashable keys
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"duplicate key {key!r} (first on line {seen[key] + 1})",
                    key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def _normalise(obj):
    """YAML dates -> ISO strings, recursively (the schema speaks strings)."""
    if isinstance(obj, dict):
        return {k: _normalise(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_normalise(v) for v in obj]
    if isinstance(obj, (_dt.date, _dt.datetime)):
        return obj.isoformat()[:10]
    return obj


def safe_load_yaml(text, rel="lot.yaml"):
    """Parse YAML with :class:`StrictSafeLoader`; errors become a LotError naming file and line.

    A Python tag (``!!python/object`` ...) is refused with a message saying so.
    """
    try:
        return yaml.load(text, Loader=StrictSafeLoader)  # noqa: S506 (safe loader subclass)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        if "python/" in str(e) or "could not determine a constructor" in str(e):
            tag = re.search(r"tag '([^']+)'", str(e))
            msg = ("lot.yaml uses the YAML tag " + (f"'{tag.group(1)}'" if tag else "")
                   + ", which is not allowed: only plain data (mappings, lists, text, numbers,"
                   " dates) is accepted; the file is never executed")
        else:
            msg = f"lot.yaml is not valid YAML: {problem}"
        raise LotError([_r(line, msg, rel)])
    except ValueError as e:  # e.g. a date like 2026-13-45 that matches the YAML date form
        raise LotError([_r(None, f"lot.yaml has an invalid value: {e}", rel)])
    except RecursionError:
        raise LotError([_r(None, "lot.yaml is nested too deeply", rel)])


def _line_index(text):
    """{path tuple: 1-based line} of every node of a YAML document (for messages)."""
    out = {}
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError:
        return out

    def walk(node, path):
        out[path] = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                kk = k.value
                out[path + (kk,)] = k.start_mark.line + 1
                walk(v, path + (kk,))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                walk(v, path + (i,))

    if root is not None:
        walk(root, ())
    return out


def _line_of(index, path):
    """Line of the deepest known prefix of ``path`` (None if unknown)."""
    path = tuple(str(p) if not isinstance(p, int) else p for p in path)
    while path:
        if path in index:
            return index[path]
        path = path[:-1]
    return index.get(())


_SCHEMA = None


def lot_schema():
    """The lot.yaml JSON schema (workflow/schemas/lot.schema.yaml)."""
    global _SCHEMA
    if _SCHEMA is None:
        _SCHEMA = yaml.safe_load(SCHEMA_PATH.read_text())
    return _SCHEMA


def _date_errors(meta, index):
    """Dates that match YYYY-MM-DD but do not exist (2026-02-30)."""
    out = []
    cands = [(("test_date",), meta.get("test_date"))]
    eq = (meta.get("stand") or {}).get("equipment") if isinstance(meta.get("stand"), dict) \
        else None
    for i, e in enumerate(eq if isinstance(eq, list) else []):
        if isinstance(e, dict):
            cands.append((("stand", "equipment", i, "calibration_due"), e.get("calibration_due")))
    for path, v in cands:
        if isinstance(v, str) and re.fullmatch(r"\d{4}-\d{2}-\d{2}", v):
            try:
                _dt.date.fromisoformat(v)
            except ValueError:
                out.append(_r(_line_of(index, path), f"lot.yaml: {'/'.join(map(str, path))}: "
                              f"'{v}' is not a valid date"))
    return out


def load_lot(lot_dir):
    """Read and validate ``lot_dir/lot.yaml``.

    Parameters
    ----------
    lot_dir : path
        The lot folder.

    Returns
    -------
    dict
        The metadata with dates as ISO strings, plus ``_sha256`` of the file.

    Raises
    ------
    LotError
        Unreadable file or YAML, a refused tag, schema violations (missing
        fields, wrong types; each naming its line), unknown format_version,
        invalid dates, a lot name outside the allowed characters.  Never any
        other exception: one bad lot must not stop the others.
    """
    import jsonschema

    rel = "lot.yaml"
    try:
        raw = (Path(lot_dir) / "lot.yaml").read_bytes()
    except OSError as e:
        raise LotError([_r(None, f"lot.yaml cannot be read: {e.strerror}")])
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise LotError([_r(raw[:e.start].count(b"\n") + 1, f"lot.yaml is not UTF-8 text "
                           f"({e.reason})")])
    meta = safe_load_yaml(text, rel)
    if not isinstance(meta, dict):
        raise LotError([_r(None, "lot.yaml is not a mapping of fields (format_version, lot, "
                           "product, ...)")])
    meta = _normalise(meta)
    index = _line_index(text)
    fv = meta.get("format_version")
    if isinstance(fv, bool) or fv not in SUPPORTED_FORMAT_VERSIONS:
        what = "missing format_version" if "format_version" not in meta else \
            f"unknown format_version {fv!r}"
        raise LotError([_r(_line_of(index, ("format_version",)), f"{what} (this software reads "
                           "archive format 1); the lot is not processed")])
    v = jsonschema.Draft202012Validator(lot_schema())
    errs = sorted(v.iter_errors(meta), key=lambda e: [str(p) for p in e.path])
    if errs:
        reasons = []
        for e in errs[:20]:
            where = "/".join(str(p) for p in e.path) or "top level"
            reasons.append(_r(_line_of(index, tuple(e.path)), f"lot.yaml: {where}: {e.message}"))
        if len(errs) > 20:
            reasons.append(_r(None, f"lot.yaml: ... and {len(errs) - 20} more schema errors"))
        raise LotError(reasons)
    bad = _date_errors(meta, index)
    if not SERIAL_RE.match(meta["lot"]):
        bad.append(_r(_line_of(index, ("lot",)), f"lot name {meta['lot']!r} is not allowed "
                      "(letters, digits, . _ - only)"))
    if bad:
        raise LotError(bad)
    meta["_sha256"] = hashlib.sha256(raw).hexdigest()
    return meta


def serial_lines(lot_dir):
    """1-based line of every item of ``serials`` in lot.yaml (list; None where unknown)."""
    try:
        text = (Path(lot_dir) / "lot.yaml").read_bytes().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError):
        return []
    index = _line_index(text)
    out, i = [], 0
    while ("serials", i) in index:
        out.append(index[("serials", i)])
        i += 1
    return out


def serial_checks(meta, lot_dir):
    """Per-serial problems found from lot.yaml alone, and warnings for the summary.

    * a serial name outside ``[A-Za-z0-9][A-Za-z0-9._-]*`` is rejected (never
      used as a path);
    * a serial listed twice is rejected (which entry is right is unknown);
    * a data folder that no serial of lot.yaml names is a warning.

    Returns
    -------
    (bad, warnings) : (dict serial -> list of reasons, list of str)
    """
    bad, warnings = {}, []
    lines = serial_lines(lot_dir)
    first = {}
    for i, s in enumerate(meta["serials"]):
        name = s["serial"]
        line = lines[i] if i < len(lines) else None
        if not SERIAL_RE.match(name):
            bad.setdefault(name, []).append(_r(line, f"serial name {name!r} is not allowed "
                                               "(letters, digits, . _ - only, starting with a "
                                               "letter or digit); not processed"))
            continue
        if name in first:
            msg = (f"serial {name} is listed twice in lot.yaml (lines {first[name]} and "
                   f"{line}); fix lot.yaml so each serial appears once")
            bad.setdefault(name, []).append(_r(line, msg))
        else:
            first[name] = line
    listed = {s["serial"] for s in meta["serials"]}
    try:
        entries = sorted(Path(lot_dir).iterdir())
    except OSError:
        entries = []
    for d in entries:
        if d.is_dir() and d.name not in listed and not d.name.startswith("."):
            warnings.append(f"data folder {d.name}/ is not listed in lot.yaml; not processed")
    return bad, warnings


def equipment_overdue(meta, lot_dir=None):
    """Reasons for equipment whose calibration was due before the test date.

    Such a lot's data may be fine, but no certificate can be issued on
    equipment out of calibration (traceability is broken).  With ``lot_dir``
    each reason names the line of the equipment in lot.yaml.
    """
    out = []
    overdue = [(i, e) for i, e in enumerate(meta["stand"]["equipment"])
               if e["calibration_due"] < meta["test_date"]]
    index = {}
    if lot_dir is not None and overdue:  # lines are looked up only when there is news
        try:
            index = _line_index((Path(lot_dir) / "lot.yaml").read_bytes().decode("utf-8-sig"))
        except (OSError, UnicodeDecodeError):
            index = {}
    for i, e in overdue:
        line = index.get(("stand", "equipment", i, "calibration_due"))
        out.append(_r(line, f"{e['role']} {e['model']} s/n {e['serial']}: calibration "
                          f"was due {e['calibration_due']}, before the test date "
                          f"{meta['test_date']}; no certificate can be issued until it "
                          "is recalibrated and the serial retested"))
    return out


def discover_lots(archive):
    """Lot folders of an archive: direct sub-folders holding lot.yaml, sorted."""
    return sorted(p.parent for p in Path(archive).glob("*/lot.yaml"))


def sha256_file(path):
    """sha256 hex digest of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
