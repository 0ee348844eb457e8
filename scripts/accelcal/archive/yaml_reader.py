"""lot.yaml as text: the strict safe YAML loader, the schema and the value checks.

* YAML is read with a safe loader only (no Python tags), which also refuses
  anchors/aliases (no "billion laughs") and duplicate keys (a second
  ``serials:`` would silently replace the first otherwise).
* The metadata is validated against ``workflow/schemas/lot.schema.yaml``;
  every error names the line of lot.yaml it concerns (:class:`LotError`).
"""
from __future__ import annotations

import datetime as _dt
import math
import re
from pathlib import Path

import yaml

from .layout import MAX_NAME_CHARS
from .safe_text import MAX_TEXT_CHARS, char_name, show, unsafe_char

#: The register's file name at the results root (config register.path default): no lot
#: folder may be called so (nor its -journal/-wal/-shm companions).
#: Largest lot.yaml read, bytes (a 500-serial lot.yaml is ~40 kB); refused before parsing.
MAX_LOT_YAML_BYTES = 1 << 20
SCHEMA_PATH = Path(__file__).resolve().parents[3] / "workflow" / "schemas" / "lot.schema.yaml"
SUPPORTED_FORMAT_VERSIONS = (1,)


class LotError(Exception):
    """The whole lot cannot be processed; ``reasons`` as in rejected.json."""

    def __init__(self, reasons):
        self.reasons = reasons
        super().__init__("; ".join(r["message"] for r in reasons))


def _r(line, message, file="lot.yaml"):
    return {"file": file, "line": line, "message": show(message, 2000)}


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
        raise LotError([_r(line, msg, rel)]) from None
    except ValueError as e:  # e.g. a date like 2026-13-45 that matches the YAML date form
        raise LotError([_r(None, f"lot.yaml has an invalid value: {e}", rel)]) from None
    except RecursionError:
        raise LotError([_r(None, "lot.yaml is nested too deeply", rel)]) from None


def _line_index(text, scalars=None):
    """{path tuple: 1-based line} of every node of a YAML document (for messages).

    With a dict ``scalars``, also fills {path: (line, tag, source text, style)} of
    every scalar node (to tell what was written from what YAML made of it).
    """
    out = {}
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except (yaml.YAMLError, RecursionError):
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
        elif scalars is not None:
            scalars[path] = (node.start_mark.line + 1, node.tag, node.value, node.style)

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


_TAG = "tag:yaml.org,2002:"
_DECIMAL_INT = re.compile(r"\A[-+]?(0|[1-9][0-9_]*)\Z", re.ASCII)   # 1_000 reads as it looks


def _where(path):
    return "/".join(str(p) for p in path) or "top level"


def _source(scalars, path, value):
    """What lot.yaml says at ``path`` (the scalar as written), else repr(value)."""
    info = scalars.get(tuple(path))
    return show(info[2], 60) if info is not None else show(repr(value), 60)


def _value_at(meta, path):
    v = meta
    for p in path:
        v = v[p]
    return v


def _int_form(src):
    t = src.lstrip("+-")
    if t[:2] in ("0o", "0O") or (len(t) > 1 and t[0] == "0" and t[1:2] not in "xXbB"):
        return "octal"
    if t[:2] in ("0x", "0X"):
        return "hexadecimal"
    if t[:2] in ("0b", "0B"):
        return "binary"
    if ":" in t:
        return "base-60"
    return "non-decimal"


def _number_errors(meta, scalars):
    """Numbers written so that YAML reads something else than a reader sees.

    * an integer in octal (``0123`` -> 83), hexadecimal, binary or base-60 form;
    * a NaN or an infinity (``.nan``, ``.inf``, ``1.0e999``): never a value of a
      stand, and a NaN passes every range check of the schema (NaN < min is false)
      and would silently shrink an uncertainty.
    Serial names are checked per serial (:func:`_serial_name_problems`).
    """
    out = []
    for path, (line, tag, src, _style) in sorted(scalars.items(), key=lambda kv: kv[1][0]):
        if len(path) == 3 and path[0] == "serials" and path[2] == "serial":
            continue
        try:
            val = _value_at(meta, path)
        except (KeyError, IndexError, TypeError):
            continue
        if tag == _TAG + "int" and not _DECIMAL_INT.match(src):
            out.append((path, _r(line, f"lot.yaml: {_where(path)}: written as {show(src, 40)}, "
                                 f"which YAML reads as the {_int_form(src)} number {val}; write "
                                 "the number in plain decimal digits (or in quotes if it is "
                                 "text)")))
        elif tag == _TAG + "float" and ":" in src:          # YAML 1.1: 1:30.5 is 90.5
            out.append((path, _r(line, f"lot.yaml: {_where(path)}: written as {show(src, 40)}, "
                                 f"which YAML reads as the base-60 number {val}; write the "
                                 "number in plain decimal digits (or in quotes if it is "
                                 "text)")))
        elif tag == _TAG + "float" and isinstance(val, float) and not math.isfinite(val):
            what = "not a number (NaN)" if val != val else "infinite"
            out.append((path, _r(line, f"lot.yaml: {_where(path)}: {show(src, 40)} is {what}: "
                                 "every number of lot.yaml must be a finite value (a stand never "
                                 "measures NaN or infinity; the field is a typing or export "
                                 "error)")))
    return out


def _text_errors(meta, index):
    """Text fields with control or invisible characters, or longer than MAX_TEXT_CHARS."""
    out = []

    def walk(v, path):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, path + (k,))
        elif isinstance(v, list):
            for i, x in enumerate(v):
                walk(x, path + (i,))
        elif isinstance(v, str):
            if len(path) == 3 and path[0] == "serials" and path[2] == "serial":
                return
            line = _line_of(index, path)
            bad = next((i for i, c in enumerate(v) if unsafe_char(c)), None)
            if bad is not None:
                out.append((path, _r(line, f"lot.yaml: {_where(path)}: contains "
                              f"{char_name(v[bad])} at character {bad + 1} ('{show(v, 60)}'): "
                              "control and invisible "
                              "characters (bidirectional overrides, zero-width characters, "
                              "lone surrogates) are not allowed in lot.yaml: a certificate "
                              "must print what the file says")))
            elif len(v) > MAX_TEXT_CHARS:
                out.append((path, _r(line, f"lot.yaml: {_where(path)}: text of {len(v)} "
                                     f"characters, at most {MAX_TEXT_CHARS} ('{show(v, 40)}')")))

    walk(meta, ())
    return out


def _serial_name_problems(meta, scalars):
    """{index: message} of serial names that cannot be names; such names are replaced in
    ``meta`` by a safe display form (never a path: :func:`serial_checks` rejects them).

    * written without quotes and read by YAML as something else than text: ``0123``
      (the octal number 83), ``1e5``, ``true``, ``2026-01-01`` (a date);
    * control or invisible characters (U+202E, lone surrogates ...);
    * longer than MAX_NAME_CHARS (outputs are folders named by the serial).
    """
    ser = meta.get("serials")
    out = {}
    if not isinstance(ser, list):
        return out
    for i, item in enumerate(ser):
        if not isinstance(item, dict) or "serial" not in item:
            continue
        name = item["serial"]
        info = scalars.get(("serials", i, "serial"))
        if info is None and not isinstance(name, str):
            item["serial"] = f"(serial of item {i + 1})"
            out[i] = "serial is not a text value (a list or mapping?); not processed"
        elif info is not None and info[1] != _TAG + "str":
            src = show(info[2], 60)
            kind = info[1][len(_TAG):] if info[1].startswith(_TAG) else info[1]
            read = {"int": f"the {_int_form(src)} number {name}" if not _DECIMAL_INT.match(src)
                    else f"the number {name}", "float": f"the number {name!r}",
                    "bool": f"the truth value {name}", "null": "nothing (null)",
                    "timestamp": "a date"}.get(kind, f"a {kind}")
            item["serial"] = src or "(empty)"
            out[i] = (f"serial {src} is written without quotes, so YAML reads it as {read}, not "
                      f"as the name '{src}'; quote it in lot.yaml (serial: \"{src}\"); "
                      "not processed")
        elif isinstance(name, str) and any(unsafe_char(c) for c in name):
            c = next(c for c in name if unsafe_char(c))
            item["serial"] = show(name, 80)
            out[i] = (f"serial name '{show(name, 80)}' contains {char_name(c)}: control and "
                      "invisible characters are not allowed in names; not processed")
        elif isinstance(name, str) and len(name) > MAX_NAME_CHARS:
            item["serial"] = show(name, 1000)     # shown whole, unless absurdly long
            out[i] = (f"serial name of {len(name)} characters ('{show(name, 40)}'), at most "
                      f"{MAX_NAME_CHARS}; not processed")
    return out


def _type_hint(err, scalars):
    """Why a value has the wrong type, in the terms of what was written."""
    if err.validator != "type":
        return ""
    info = scalars.get(tuple(err.path))
    if info is None:
        return ""
    line, tag, src, style = info
    if err.validator_value == "string" and style is None and tag != _TAG + "str":
        return f" (written without quotes, YAML reads {show(src, 40)} as a " \
               f"{tag[len(_TAG):] if tag.startswith(_TAG) else tag}; write \"{show(src, 40)}\")"
    if err.validator_value == "number" and isinstance(err.instance, str):
        try:
            float(err.instance)
        except ValueError:
            return ""
        if style is None:
            # YAML 1.1 floats need a decimal point and, with an exponent, its sign
            m = re.fullmatch(r"([-+]?[0-9]+)(\.[0-9]*)?(?:[eE]([-+]?)([0-9]+))?", src.strip())
            fixed = (m.group(1) + (m.group(2) or ".0") + (
                f"e{m.group(3) or '+'}{m.group(4)}" if m.group(4) else "")) if m else None
            return (f" (YAML 1.1 reads {show(src, 40)} as text, not as a number: a number "
                    "needs a decimal point and a signed exponent"
                    + (f"; write {fixed}" if fixed else "") + ")")
        return " (it is in quotes: write the number without them)"
    return ""
