"""Copies across a lot: serials whose data files are byte-identical to another's.

The files of a lot are bucketed by size and head before any is hashed, so a lot of
500 serials compares only the files that can be equal (``identical_data`` flag).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from . import safe_fs
from .layout import serial_name_problem
from .safe_fs import MAX_FILE_BYTES, Refused, walk_tree_stat
from .safe_text import show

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
                raw = safe_fs.read_regular(p, prefix=_HEAD_BYTES if head else None)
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
