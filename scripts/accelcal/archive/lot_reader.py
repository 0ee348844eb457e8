"""The one lot loader: lot.yaml read, validated and checked against the lot folder.

:func:`read_lot` / :func:`load_lot` (archive format v1, read-only), the per-serial
checks of the lot folder (:func:`serial_checks`), the equipment's calibration dates
(:func:`equipment_overdue`), lot discovery (:func:`discover_lots`) and the lot-level
fields that enter a serial's stamp (:func:`lot_fields`).  The YAML reader and schema
are :mod:`accelcal.archive.lot_reader.yaml_reader`, the file system's reads
:mod:`accelcal.archive.lot_reader.safe_fs`.
"""
from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import NamedTuple

from . import safe_fs, yaml_reader
from .layout import MAX_NAME_CHARS, SERIAL_RE, serial_name_problem
from .safe_fs import Refused, list_dir, lstat_kind, refusal
from .safe_text import show
from .yaml_reader import (
    MAX_LOT_YAML_BYTES,
    SUPPORTED_FORMAT_VERSIONS,
    LotError,
    _date_errors,
    _line_index,
    _line_of,
    _normalise,
    _number_errors,
    _r,
    _serial_name_problems,
    _source,
    _text_errors,
    _type_hint,
    lot_schema,
)


class LotReading(NamedTuple):
    """One lot as :func:`read_lot` found it (JSON-serialisable fields: the plan caches it).

    ``meta``: validated lot.yaml (:func:`load_lot`) or None; ``error``: the
    whole-lot reasons (:class:`LotError`) or None; ``bad``: {serial: reasons}
    and ``warnings`` (list of str) of :func:`serial_checks`.
    """

    meta: dict | None
    error: list | None
    bad: dict
    warnings: list


def read_lot(lot_dir):
    """The one lot loader: lot.yaml read once, validated, its serials checked.

    Used by the plan (:func:`accelcal.run.batches.read_lot`, cached per lot folder),
    the in-process runner and the stamps (through the plan's lot fields); batch
    jobs never call it (their serials' entries come as params).  Never raises
    for bad data: a bad lot comes back with ``error`` set, so the other lots go on.
    """
    try:
        meta, index = _load_lot(lot_dir)
    except LotError as e:
        return LotReading(None, e.reasons, {}, [])
    bad, warnings = serial_checks(meta, lot_dir, lines=_serial_lines_of(index))
    return LotReading(meta, None, bad, warnings)


def load_lot(lot_dir):
    """Read and validate ``lot_dir/lot.yaml`` (:func:`read_lot` adds the serial checks).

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
    return _load_lot(lot_dir)[0]


def _load_lot(lot_dir):
    """(meta, line index) of :func:`load_lot`: lot.yaml is read once."""
    import jsonschema

    rel = "lot.yaml"
    kind, _ = lstat_kind(lot_dir)
    if kind != "folder":
        raise LotError([_r(None, f"the lot folder {refusal(kind, 'a folder')}")])
    try:
        raw = safe_fs.read_regular(Path(lot_dir) / "lot.yaml", MAX_LOT_YAML_BYTES)
    except Refused as e:
        raise LotError([_r(None, f"lot.yaml {e}".replace("any stand file", "a lot.yaml"))]) \
            from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise LotError([_r(raw[:e.start].count(b"\n") + 1, f"lot.yaml is not UTF-8 text "
                           f"({e.reason}: byte 0x{raw[e.start]:02X})")]) from None
    meta = yaml_reader.safe_load_yaml(text, rel)
    if not isinstance(meta, dict):
        raise LotError([_r(None, "lot.yaml is not a mapping of fields (format_version, lot, "
                           "product, ...)")])
    meta = _normalise(meta)
    scalars = {}
    index = _line_index(text, scalars)
    fv = meta.get("format_version")
    if type(fv) is not int or fv not in SUPPORTED_FORMAT_VERSIONS:
        if "format_version" not in meta:
            what = "missing format_version"
        elif isinstance(fv, float) and math.isfinite(fv) and fv == int(fv):
            what = (f"format_version: {_source(scalars, ('format_version',), fv)} is a decimal "
                    "number, not the integer format version")
        else:
            what = f"unknown format_version {fv!r}"
        raise LotError([_r(_line_of(index, ("format_version",)), f"{what} (this software reads "
                           "archive format 1, written format_version: 1); the lot is not "
                           "processed")])
    problems = {i: [_r(_line_of(index, ("serials", i)), m)]
                for i, m in _serial_name_problems(meta, scalars).items()}
    bad = _number_errors(meta, scalars) + _text_errors(meta, index)
    said = {path for path, _ in bad}
    v = jsonschema.Draft202012Validator(lot_schema())
    for e in sorted(v.iter_errors(meta), key=lambda e: [str(p) for p in e.path]):
        if tuple(e.path) in said:
            continue  # a NaN is not also "greater than the maximum"
        where = "/".join(str(p) for p in e.path) or "top level"
        bad.append((tuple(e.path), _r(_line_of(index, tuple(e.path)), f"lot.yaml: {where}: "
                                      f"{show(e.message, 300)}{_type_hint(e, scalars)}")))
    # a problem of one serial's entry (its resistor is NaN, missing, negative ...) rejects
    # that serial only; anything else, the whole lot
    lot_bad = []
    for path, r in bad:
        i = path[1] if len(path) >= 2 and path[0] == "serials" else None
        item = meta["serials"][i] if isinstance(meta.get("serials"), list) and isinstance(
            i, int) and i < len(meta["serials"]) else None
        if isinstance(item, dict) and isinstance(item.get("serial"), str):
            problems.setdefault(i, []).append(r)
        else:
            lot_bad.append(r)
    if lot_bad:
        raise LotError(lot_bad[:20] + ([_r(None, f"lot.yaml: ... and {len(lot_bad) - 20} "
                                           "more problems")] if len(lot_bad) > 20 else []))
    bad = _date_errors(meta, index)
    if not SERIAL_RE.match(meta["lot"]):
        bad.append(_r(_line_of(index, ("lot",)), f"lot name {show(meta['lot'], 80)!r} is not "
                      f"allowed (letters, digits, . _ - only, at most {MAX_NAME_CHARS} "
                      "characters)"))
    if bad:
        raise LotError(bad)
    if problems:
        meta["_serial_problems"] = problems
    meta["_sha256"] = hashlib.sha256(raw).hexdigest()
    return meta, index


def _lot_text(lot_dir):
    """lot.yaml's text read safely (None when it cannot be: load_lot reports why)."""
    try:
        raw = safe_fs.read_regular(Path(lot_dir) / "lot.yaml", MAX_LOT_YAML_BYTES)
        return raw.decode("utf-8-sig")
    except (Refused, UnicodeDecodeError):
        return None


def serial_lines(lot_dir):
    """1-based line of every item of ``serials`` in lot.yaml (list; None where unknown)."""
    text = _lot_text(lot_dir)
    return [] if text is None else _serial_lines_of(_line_index(text))


def _serial_lines_of(index):
    out, i = [], 0
    while ("serials", i) in index:
        out.append(index[("serials", i)])
        i += 1
    return out


def serial_checks(meta, lot_dir, lines=None):
    """Per-serial problems found from lot.yaml alone, and warnings for the summary.

    * a serial name that cannot be a name (:func:`serial_name_problem`, and the
      problems load_lot found: unquoted numbers, invisible characters) is
      rejected (never used as a path);
    * a serial listed twice is rejected (which entry is right is unknown);
    * a data folder that no serial of lot.yaml names is a warning.

    ``lines``: the 1-based line of every serial item (:func:`read_lot` passes
    those of its parse; else lot.yaml is read again for them).

    Returns
    -------
    (bad, warnings) : (dict serial -> list of reasons, list of str)
    """
    bad, warnings = {}, []
    if lines is None:
        lines = serial_lines(lot_dir)
    problems = meta.get("_serial_problems") or {}
    first = {}
    for i, s in enumerate(meta["serials"]):
        name = s["serial"]
        line = lines[i] if i < len(lines) else None
        given = problems.get(i) or problems.get(str(i))
        if given:
            bad.setdefault(name, []).extend(given)
            continue
        why = serial_name_problem(name)
        if why is not None:
            bad.setdefault(name, []).append(_r(line, why + "; not processed"))
            continue
        if name in first:
            msg = (f"serial {name} is listed twice in lot.yaml (lines {first[name]} and "
                   f"{line}); fix lot.yaml so each serial appears once")
            bad.setdefault(name, []).append(_r(line, msg))
        else:
            first[name] = line
    listed = {s["serial"] for s in meta["serials"]}
    for name, kind in list_dir(lot_dir):
        if kind == "folder" and name not in listed:
            warnings.append(f"data folder {show(name, 80)}/ is not listed in lot.yaml; not "
                            "processed")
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
        text = _lot_text(lot_dir)
        index = {} if text is None else _line_index(text)
    for i, e in overdue:
        line = index.get(("stand", "equipment", i, "calibration_due"))
        out.append(_r(line, f"{e['role']} {e['model']} s/n {e['serial']}: calibration "
                          f"was due {e['calibration_due']}, before the test date "
                          f"{meta['test_date']}; no certificate can be issued until it "
                          "is recalibrated and the serial retested"))
    return out


def discover_lots(archive):
    """Lot folders of an archive, sorted.

    A lot is a direct sub-folder (a real folder, not a link) holding an entry
    ``lot.yaml`` -- of any kind: a lot.yaml that is a link or a FIFO makes a lot
    that :func:`load_lot` refuses, so it is reported.  A link at the top of the
    archive is reported the same way (as a lot whose folder is refused); it is
    never followed.  Hidden folders (``.snapshot/``, ``.Trash``) are not lots.
    A folder named like the register (``register.sqlite``) is a lot like any
    other: the register lives in the results root's hidden state folder
    (``.accelcal/``), where no lot's outputs can be.
    """
    root = Path(archive)
    out = []
    for name, kind in list_dir(root):
        p = root / name
        if kind == "folder" and lstat_kind(p / "lot.yaml")[0] is not None:
            out.append(p)
        elif kind == "symbolic link":
            out.append(p)
    return out


def lot_fields(meta):
    """lot.yaml without its serial lists and file hash (what every serial of the lot shares).

    ``_data_serials`` (the lot's serials with data, for the copy check) is left out
    like ``serials``: a serial added to the lot changes no other serial's stamp.
    """
    return {k: v for k, v in meta.items() if k not in ("serials", "_sha256", "_data_serials")}
