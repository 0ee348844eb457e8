"""Lot discovery and lot.yaml validation (archive format v1).  Read-only.

* YAML is read with a safe loader only (no Python tags), which also refuses
  anchors/aliases (no "billion laughs") and duplicate keys (a second
  ``serials:`` would silently replace the first otherwise).
* The metadata is validated against ``workflow/schemas/lot.schema.yaml``;
  every error names the line of lot.yaml it concerns.
* Serial names are checked against ``[A-Za-z0-9][A-Za-z0-9._-]*`` (at most
  ``MAX_NAME_CHARS``, not the name of an output file) before any is used as a
  path.
* The archive is untrusted: every entry is examined with ``lstat`` (never
  following a link) before anything else is done with it, only regular files
  inside the archive are opened (``O_NOFOLLOW | O_NONBLOCK``, re-checked with
  ``fstat``) and every read is bounded (:func:`read_regular`).  Links, FIFOs,
  sockets, devices and folders where a file belongs are named as such, never
  read (docs/validation.md, "Hostile archives").
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import math
import os
import re
import stat as _stat
import unicodedata
from pathlib import Path
from typing import NamedTuple

import yaml

#: Longest serial (and lot) name, characters: far above any stand's serials (AL15-00123),
#: far below the file-system limit of 255 bytes a name (outputs are folders named so).
MAX_NAME_CHARS = 64
#: Allowed serial (and lot) names; \\A..\\Z so that a trailing newline does not match.
SERIAL_RE = re.compile(r"\A[A-Za-z0-9][A-Za-z0-9._-]{0,%d}\Z" % (MAX_NAME_CHARS - 1))
#: Names a serial may not have: files and folders the pipeline writes next to the
#: serials' output folders (results/<lot>/...) or next to the lots (the register).
RESERVED_NAMES = ("rejected.json", "lot-summary.csv", "lot-summary.html", "lot-summary.log",
                  "lot-compensation.csv",
                  "register.sqlite", "register.sqlite-journal", "register.sqlite-wal",
                  "register.sqlite-shm", "results.json", "certificate.pdf")
#: The register's file name at the results root (config register.path default): no lot
#: folder may be called so (nor its -journal/-wal/-shm companions).
#: Largest lot.yaml read, bytes (a 500-serial lot.yaml is ~40 kB); refused before parsing.
MAX_LOT_YAML_BYTES = 1 << 20
#: Largest archive data file read, bytes (a stand file is at most a few MB: a 24 h
#: launch at 1 Hz is ~3 MB).  Larger files are refused by their size, unread.
MAX_FILE_BYTES = 64 << 20
#: Longest text field of lot.yaml (operator, customer, equipment model ...), characters.
MAX_TEXT_CHARS = 200
SCHEMA_PATH = Path(__file__).resolve().parents[2] / "workflow" / "schemas" / "lot.schema.yaml"
SUPPORTED_FORMAT_VERSIONS = (1,)


# --- text from the archive, safe to show ------------------------------------------------------

#: Unicode categories never let through unescaped: controls, format characters (bidi
#: overrides such as U+202E, zero-width ...), lone surrogates, private use, unassigned,
#: line/paragraph separators.
_UNSAFE_CATEGORIES = frozenset(("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"))


def unsafe_char(c):
    """True for a character that must not reach a certificate, a summary or a log as is."""
    return unicodedata.category(c) in _UNSAFE_CATEGORIES


def _esc(c):
    o = ord(c)
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}" if o < 0x10000 else f"\\U{o:08x}"


def show(text, limit=120):
    """``text`` safe to print: unsafe characters escaped (``\x07``, ``\u202e``, ``\udcff``),
    cut after ``limit`` characters with the full length stated."""
    text = str(text)
    out = "".join(_esc(c) if unsafe_char(c) else c for c in text[:limit])
    if len(text) > limit:
        out += f"... ({len(text)} characters)"
    return out


def char_name(c):
    """'U+202E RIGHT-TO-LEFT OVERRIDE' (name where Unicode has one)."""
    name = unicodedata.name(c, "")
    return f"U+{ord(c):04X}" + (f" {name}" if name else "")


# --- the untrusted file system of the archive ---------------------------------------------------

class Refused(Exception):
    """An archive entry that is not read; the message says why (without the entry's name)."""


_KINDS = ((_stat.S_ISREG, "regular file"), (_stat.S_ISDIR, "folder"),
          (_stat.S_ISLNK, "symbolic link"), (_stat.S_ISFIFO, "FIFO (named pipe)"),
          (_stat.S_ISSOCK, "socket"), (_stat.S_ISCHR, "character device"),
          (_stat.S_ISBLK, "block device"))


def kind_of(mode):
    """What an ``st_mode`` is: 'regular file', 'folder', 'symbolic link', 'FIFO (named pipe)'."""
    return next((name for test, name in _KINDS if test(mode)), "special file")


def lstat_kind(path):
    """(kind, stat result) of ``path`` without following a link; (None, None) if absent."""
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None, None
    except OSError as e:  # e.g. ENAMETOOLONG, EACCES
        return f"unreadable entry ({e.strerror})", None
    return kind_of(st.st_mode), st


def refusal(kind, wanted="a regular file"):
    """Why an entry of ``kind`` is not used where ``wanted`` belongs (a message fragment)."""
    if kind is None:
        return "does not exist"
    if kind == "symbolic link":
        return ("is a symbolic link; links are not followed (the archive must hold the data "
                "itself); not read")
    article = "an" if kind[0] in "aeiou" else "a"
    return f"is {article} {kind}, not {wanted}; not read"


def serial_folder_problem(lot_dir, serial):
    """Why ``lot_dir/serial`` is not a serial's data folder (a message), None when it is one.

    Used where the run is planned and where a serial is processed: one message for both.
    """
    kind, _ = lstat_kind(Path(lot_dir) / serial)
    if kind == "folder":
        return None
    if kind is None:
        return f"no data folder {serial}/ for a serial listed in lot.yaml"
    return f"the data folder {serial}/ {refusal(kind, 'a folder')}"


def size_text(n):
    """A size in MiB: '312 MiB', '1.5 MiB', '0.0191 MiB'."""
    v = n / 2**20
    return f"{v:.0f} MiB" if v >= 10 else f"{v:.1f} MiB" if v >= 1 else f"{v:.3g} MiB"


_OPEN_FLAGS = (os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
               | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))


def read_regular(path, max_bytes=MAX_FILE_BYTES, prefix=None):
    """Bytes of a regular file of the archive, at most ``max_bytes`` (with ``prefix``:
    only its first ``prefix`` bytes).

    Checked with ``lstat`` first (a link, FIFO, socket, device or folder is refused
    without being opened), then opened with ``O_NOFOLLOW | O_NONBLOCK`` (so a file
    swapped for a link or a FIFO in between neither is followed nor blocks) and
    re-checked with ``fstat``; the size is checked before reading and the read stops
    at ``max_bytes`` + 1 bytes whatever the file claims.

    Raises
    ------
    Refused
        With the reason (not naming the file: the caller does).
    """
    kind, st = lstat_kind(path)
    if kind != "regular file":
        raise Refused(refusal(kind))
    if st.st_size > max_bytes:
        raise Refused(f"is {size_text(st.st_size)}, larger than any stand file can be "
                      f"({size_text(max_bytes)} limit); not read")
    try:
        fd = os.open(path, _OPEN_FLAGS)
    except OSError as e:
        raise Refused(f"cannot be read: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not _stat.S_ISREG(st.st_mode):
            raise Refused(refusal(kind_of(st.st_mode)))
        chunks, n = [], 0
        stop = max_bytes if prefix is None else min(prefix, max_bytes) - 1
        while n <= stop:
            b = os.read(fd, min(1 << 20, stop + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
        if n > max_bytes:
            raise Refused(f"is larger than any stand file can be ({size_text(max_bytes)} "
                          "limit); not read")
        return b"".join(chunks)
    except OSError as e:
        raise Refused(f"cannot be read: {e.strerror}") from None
    finally:
        os.close(fd)


def _scan(path, hidden):
    """Sorted [(name, kind, lstat result or None)] of a folder's entries (see list_dir)."""
    out = []
    try:
        with os.scandir(path) as it:
            for e in it:
                if e.name.startswith(".") and not hidden:
                    continue
                try:
                    st = e.stat(follow_symlinks=False)
                    k = kind_of(st.st_mode)
                except OSError as err:
                    st, k = None, f"unreadable entry ({err.strerror})"
                out.append((e.name, k, st))
    except OSError:
        return []
    out.sort(key=lambda x: (x[0], x[1]))
    return out


def list_dir(path, hidden=False):
    """Sorted [(name, kind)] of the entries of a folder, links not followed.

    Hidden entries (``.name``: ``.snapshot``, ``.DS_Store``) are left out unless
    ``hidden``.  The caller checks first that ``path`` itself is a real folder
    (:func:`lstat_kind`); an unreadable folder gives [].
    """
    return [(name, k) for name, k, _st in _scan(path, hidden)]


def is_real_dir(path):
    """True when ``path`` is a folder itself (not a link to one)."""
    return lstat_kind(path)[0] == "folder"


def serial_files(lot_dir, serial):
    """Every entry under a serial's folder: sorted [(relative name, sha256 or kind)].

    For the per-serial stamps.  Never follows a link, never opens anything but a
    regular file within the size limit (others contribute their kind and size), so
    a FIFO or a link to /dev/zero cannot hang it and no byte outside the archive
    is read.
    """
    lot_dir = Path(lot_dir)
    out = []
    for p, k in walk_tree(lot_dir / serial, hidden=True):
        rel = show(p.relative_to(lot_dir).as_posix(), 10**4)  # undecodable names: escaped
        if k == "regular file":
            try:
                out.append((rel, hashlib.sha256(read_regular(p)).hexdigest()))
                continue
            except Refused:
                _, st = lstat_kind(p)
                k = f"not read ({st.st_size if st else '?'} bytes)"
        out.append((rel, k))
    return sorted(out)


#: Deepest folder level below a serial's folder that is looked into (the contract has
#: 3: tumble/OA/T+20/); deeper entries are reported by the checks of each level.
MAX_DEPTH = 6


def walk_tree(root, hidden=False, max_depth=MAX_DEPTH):
    """(path, kind) of every entry under a real folder, links not followed, iteratively
    and at most ``max_depth`` folder levels deep (no recursion limit to hit)."""
    for p, _rel, k, _st in walk_tree_stat(root, hidden, max_depth):
        yield p, k


def walk_tree_stat(root, hidden=False, max_depth=MAX_DEPTH):
    """(path, relative name, kind, lstat result) of every entry under a real folder.

    :func:`walk_tree`'s entries in its order, with the ``lstat`` that gave their
    kind (one ``os.DirEntry.stat`` each, not a second ``lstat``) and their name
    relative to ``root`` (``/``-separated, as ``os.path.relpath`` gives it for
    these paths; built on the way down).  The result is None where the entry
    could not be read (kind "unreadable entry (…)").
    """
    if not is_real_dir(root):
        return
    stack = [(Path(root), "", 0)]
    while stack:
        d, rel_d, depth = stack.pop()
        for name, k, st in _scan(d, hidden):
            rel = f"{rel_d}/{name}" if rel_d else name
            if k == "folder":
                if depth < max_depth:
                    stack.append((d / name, rel, depth + 1))
                continue
            yield d / name, rel, k, st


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

    Used by the plan (:func:`accelcal.batches.read_lot`, cached per lot folder),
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
        raw = read_regular(Path(lot_dir) / "lot.yaml", MAX_LOT_YAML_BYTES)
    except Refused as e:
        raise LotError([_r(None, f"lot.yaml {e}".replace("any stand file", "a lot.yaml"))]) \
            from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise LotError([_r(raw[:e.start].count(b"\n") + 1, f"lot.yaml is not UTF-8 text "
                           f"({e.reason}: byte 0x{raw[e.start]:02X})")]) from None
    meta = safe_load_yaml(text, rel)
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
        return read_regular(Path(lot_dir) / "lot.yaml", MAX_LOT_YAML_BYTES).decode("utf-8-sig")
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


def serial_name_problem(name):
    """Why ``name`` cannot be a serial (or lot) name, or None.

    Outside ``[A-Za-z0-9][A-Za-z0-9._-]*``, longer than MAX_NAME_CHARS, or the name
    of a file the pipeline writes (``rejected.json``, ``lot-summary.csv``,
    ``register.sqlite`` ..., compared without case: case-insensitive file systems).
    """
    if not isinstance(name, str):
        return f"serial name {show(repr(name), 60)} is not text"
    if len(name) > MAX_NAME_CHARS:
        return (f"serial name of {len(name)} characters ('{show(name, 40)}'), at most "
                f"{MAX_NAME_CHARS}")
    if not SERIAL_RE.match(name):
        return (f"serial name {show(repr(name), 80)} is not allowed (letters, digits, . _ - "
                "only, starting with a letter or digit)")
    if name.lower() in RESERVED_NAMES:
        return (f"serial name '{name}' is the name of an output file of the pipeline "
                f"(results/<lot>/{name} or the register); a serial cannot be called so")
    return None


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


#: Bytes compared first when two data files have the same size (readings carry noise, so
#: two recordings differ within their first rows; only equal heads are compared in full).
_HEAD_BYTES = 4096
_LOT_FILES = {}


def _lot_data_files(lot_dir, names):
    """{size: [(serial, relative name, path)]} of the regular files under the serials' folders.

    Cached per lot folder and serial list for the life of the process (a chunk job
    checks its serials against the same lot).
    """
    key = (str(lot_dir), tuple(names))
    if key not in _LOT_FILES:
        by_size = {}
        for name in names:
            if serial_name_problem(name) is not None:
                continue
            for p, rel, k, st in walk_tree_stat(Path(lot_dir) / name):
                if k == "regular file" and st is not None and 0 < st.st_size <= MAX_FILE_BYTES:
                    by_size.setdefault(st.st_size, []).append((name, f"{name}/{rel}", p))
        _LOT_FILES.clear()              # one lot at a time: bounded memory
        _LOT_FILES[key] = (by_size, {})
    return _LOT_FILES[key]


def identical_files(lot_dir, meta, serial):
    """Data files of ``serial`` byte-identical to another data file of the lot.

    Two recordings of real readings are never identical to the last digit: such a
    pair is a copy error on the stand (one serial's files written for another, or
    one cycle saved twice).  Files are grouped by size (lstat), equal sizes compare
    their first 4 KiB, equal heads their sha256; only regular files within the size
    limit are read.

    The lot is ``meta["_data_serials"]`` when given (a batch job's ``meta`` lists
    only the batch's serials; the plan passes every serial of the lot with a data
    folder, so the check does not depend on how the serials are batched), else
    the serials of ``meta["serials"]``.

    Returns
    -------
    list of (file, twin) : relative names (lot folder), ``file`` under ``serial``
    """
    names = meta.get("_data_serials") or list(dict.fromkeys(
        s["serial"] for s in meta["serials"] if isinstance(s.get("serial"), str)))
    by_size, memo = _lot_data_files(lot_dir, names)

    def digest(p, head):
        k = (p, head)
        if k not in memo:
            try:
                raw = read_regular(p, prefix=_HEAD_BYTES if head else None)
            except Refused:
                raw = None
            memo[k] = None if raw is None else hashlib.sha256(raw).hexdigest()
        return memo[k]

    def by_head(size, group):
        # the files of one size by the sha256 of their first 4 KiB (once per lot and
        # size): a file is compared with the files of its own head only, O(group) a
        # serial instead of O(own files x group)
        k = ("heads", size)
        if k not in memo:
            heads = {}
            for _, rel2, p2 in group:
                heads.setdefault(digest(p2, True), []).append((rel2, p2))
            memo[k] = heads
        return memo[k]

    out = []
    for size, group in by_size.items():
        mine = [g for g in group if g[0] == serial]
        if not mine or len(group) < 2:
            continue
        heads = by_head(size, group)
        for _, rel, p in mine:
            h = digest(p, True)
            if h is None:
                continue
            for rel2, p2 in heads[h]:
                if rel2 != rel and digest(p, False) == digest(p2, False):
                    out.append((rel, rel2))
    return sorted(out)


def identical_serials(lot_dir, meta, serial):
    """Sorted names of the other serials of the lot with a file identical to one of
    ``serial``'s (:func:`identical_files`; memoised, so cheap after it)."""
    return sorted({twin.split("/", 1)[0] for _, twin in identical_files(lot_dir, meta, serial)}
                  - {serial})


def identical_data_flags(lot_dir, meta, serial):
    """``quality_flags`` entries (code ``identical_data``) for :func:`identical_files`.

    One flag per other serial whose files are copies (naming the first file and the
    count), one per pair of identical files within the serial itself.
    """
    pairs = identical_files(lot_dir, meta, serial)
    by_twin = {}
    for rel, twin in pairs:
        owner = twin.split("/", 1)[0]
        by_twin.setdefault(owner if owner != serial else twin, []).append((rel, twin))
    flags = []
    for owner, ps in sorted(by_twin.items()):
        rel, twin = ps[0]
        if owner == twin:   # within the serial
            what = f"{rel} is byte-identical to {twin} of the same serial"
        elif len(ps) == 1:
            what = f"{rel} is byte-identical to {twin} of serial {owner}"
        else:
            what = (f"{len(ps)} data files of {serial} are byte-identical to files of serial "
                    f"{owner} (first: {rel} = {twin})")
        flags.append({"code": "identical_data", "file": rel, "line": None,
                      "message": show(f"{what}: two recordings of real readings are never "
                                      "identical to the last digit; a copy error on the stand? "
                                      "Check which accelerometer the data belong to", 600)})
    return flags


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


def sha256_file(path):
    """sha256 hex digest of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
