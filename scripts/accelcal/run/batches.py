"""The plan of a run: lots, batches of serials across lots, checked manifests, the run lock.

Used by the workflow (workflow/rules/common.smk) in the Snakemake process and by
the ``issue`` job; no Snakemake import, so every function is testable alone.

* **Lots** are the direct, non-hidden sub-folders of the archive holding a
  ``lot.yaml`` (``.snapshot/`` and other hidden folders are not lots).  Each
  lot.yaml is read once per run here (O(N) in its serials); jobs never read it.
* **Duplicate lot ids**: two folders whose lot.yaml name the same ``lot`` are
  both refused, each with a reason naming both folders.
* **Batches**: the serials of every lot (in lot order, then lot.yaml order)
  are cut into consecutive batches of ``batch.serials_per_job`` -- a job takes
  serials across lots, so the cost per serial does not depend on how serials
  are grouped into lots.  Jobs are keyed by the batch index only: no lot or
  serial name is ever a Snakemake wildcard or path pattern.
* **Manifests**: a batch job writes ``<results>/.accelcal/batches/batchK.json``
  listing the statuses and every output file it vouches for (sha256, size,
  mtime).  :func:`check_manifest` (run when the DAG is built) sets aside a
  manifest whose files are missing or differ, so Snakemake redoes that batch.
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import socket
import sys
import time
from pathlib import Path

from ..archive import lot_reader, safe_fs
from . import fingerprint

STATE_DIR = ".accelcal"          # under the results root; hidden: never a lot folder


def state_dir(results_root):
    return Path(results_root) / STATE_DIR


def manifest_path(results_root, index):
    return state_dir(results_root) / "batches" / f"batch{index}.json"


def receipt_path(results_root):
    return state_dir(results_root) / "issued.json"


def _reason(message, file="lot.yaml", line=None):
    return {"file": file, "line": line, "message": message}


def _lot_key(d):
    """What the reading of one lot depends on: lot.yaml's and the folder's stat, the code."""
    # lstat: a lot.yaml that is a link (refused by lot_reader.load_lot) is never followed
    a, b = os.lstat(d / "lot.yaml"), os.lstat(d)
    return [str(d), a.st_size, a.st_mtime_ns, a.st_ino, b.st_mtime_ns, b.st_ino,
            fingerprint.lot_reader_sha256()]


def read_lot(d, cache_dir=None, write_cache=False):
    """:func:`accelcal.archive.lot_reader.read_lot` (meta, error, bad, warnings) of one lot, cached.

    With ``cache_dir`` the result is memoised per lot folder, keyed by the stat of
    lot.yaml and of the folder (a serial folder added or removed changes the
    folder's mtime) and by the code: processes that only need the plan (Snakemake
    jobs on other nodes re-read the workflow) do not parse lot.yaml again.
    Only the main Snakemake process writes the cache (``write_cache``).
    """
    try:
        key = _lot_key(d)
    except OSError:  # lot.yaml unreadable (e.g. a dangling link): no cache, load_lot says why
        key, cache_dir = None, None
    cp = None
    if cache_dir is not None:
        cp = Path(cache_dir) / (hashlib.sha256(str(d).encode()).hexdigest()[:32] + ".json")
        try:
            rec = json.loads(cp.read_text())
            if rec.get("key") == key:
                return rec["meta"], rec["error"], rec["bad"], rec["warnings"]
        except (OSError, ValueError, AttributeError):
            pass
    meta, error, bad, warnings = lot_reader.read_lot(d)
    if cp is not None and write_cache:
        try:
            cp.parent.mkdir(parents=True, exist_ok=True)
            tmp = cp.with_name(f".{cp.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps({"key": key, "meta": meta, "error": error, "bad": bad,
                                       "warnings": warnings}))
            os.replace(tmp, cp)
        except OSError:
            pass  # a cache only
    return meta, error, bad, warnings


def plan(archive_dir, results_root, cfg, register_path=None, cache=False, write_cache=False):
    """Lots and batches of one run.

    Returns
    -------
    dict
        ``lots``: list (archive order) of dicts ``dir`` (str), ``folder``
        (folder name, also the results folder name), ``out`` (results folder),
        ``error`` (whole-lot reasons or None), ``fields`` (lot-level fields),
        ``names`` (unique serial names in lot.yaml order), ``rejects``
        ({serial: reasons} known from lot.yaml and the folder listing alone),
        ``warnings``; ``batches``: list of lists of ``(lot index, serial entry)``.
    """
    results_root = Path(results_root)
    lots, by_id = [], {}
    for d in lot_reader.discover_lots(archive_dir):   # hidden folders are not lots
        lot = {"dir": str(d), "folder": d.name, "out": str(results_root / d.name),
               "error": None, "fields": None, "names": [], "rejects": {}, "warnings": [],
               "entries": [], "data_serials": []}
        lots.append(lot)
        if register_path is not None and Path(lot["out"]).resolve() == \
                Path(register_path).resolve():
            lot["error"] = [_reason(f"the lot folder {d.name}/ has the name of the register "
                                    f"of issued certificates ({register_path}); rename the "
                                    "folder or set register.path")]
            continue
        meta, error, bad, lot["warnings"] = read_lot(
            d, state_dir(results_root) / "plan-cache" if cache else None, write_cache)
        if error is not None:
            lot["error"] = error
            continue
        lot["fields"] = lot_reader.lot_fields(meta)
        by_id.setdefault(meta["lot"], []).append(lot)
        seen = set()
        for s in meta["serials"]:
            name = s["serial"]
            if name in seen:
                continue
            seen.add(name)
            lot["names"].append(name)
            if name in bad:
                lot["rejects"][name] = bad[name]
            elif (why := safe_fs.serial_folder_problem(d, name)) is not None:
                lot["rejects"][name] = [_reason(why, file=name)]   # a link is not a folder
            else:
                lot["entries"].append(s)
        # every serial of the lot with a data folder: what each serial's files are compared
        # with (copy_check.identical_files), whichever batch the serial lands in
        lot["data_serials"] = [e["serial"] for e in lot["entries"]]
    for lot_id, same in by_id.items():
        if len(same) > 1:
            folders = ", ".join(f"{x['folder']}/" for x in same)
            for x in same:
                x["error"] = [_reason(f"lot id {lot_id!r} is used by {len(same)} archive "
                                      f"folders ({folders}); none of them is processed until "
                                      "each lot id appears once")]
                x["entries"] = []
                x["data_serials"] = []
    items = [(i, e) for i, lot in enumerate(lots) if lot["error"] is None
             for e in lot["entries"]]
    b = cfg.get("batch", {})
    n = max(1, min(b.get("serials_per_job", 50), -(-len(items) // b.get("min_jobs", 2))))
    batches = [items[i:i + n] for i in range(0, len(items), n)]
    for lot in lots:
        del lot["entries"]
    return {"lots": lots, "batches": batches}


def batch_groups(p, index):
    """The params of batch ``index``: per lot, its folder, lot-level fields and entries.

    ``data_serials`` (every serial of the lot with a data folder, not only the
    batch's) is what the byte-identical data check compares with.
    """
    groups = []
    for li, entry in p["batches"][index]:
        lot = p["lots"][li]
        if not groups or groups[-1]["lot_index"] != li:
            groups.append({"lot_index": li, "lot_dir": lot["dir"], "out_dir": lot["out"],
                           "fields": lot["fields"], "data_serials": lot["data_serials"],
                           "entries": []})
        groups[-1]["entries"].append(entry)
    return groups


# --------------------------------------------------------------------------- manifests
def file_record(path):
    """{sha256, size, mtime_ns} of a file (what a manifest vouches for)."""
    st = os.stat(path)
    return {"sha256": safe_fs.sha256_file(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def files_differ(results_root, files):
    """Files of a manifest (relative to the results root) that are missing or differ.

    Size and mtime equal to the recorded ones: taken as unchanged; otherwise the
    sha256 decides (a copy or a touch with the same bytes is not a change).
    """
    bad = []
    for rel, rec in files.items():
        p = Path(results_root) / rel
        try:
            st = os.stat(p)
        except OSError:
            bad.append((rel, "missing"))
            continue
        if st.st_size == rec["size"] and st.st_mtime_ns == rec["mtime_ns"]:
            continue
        if st.st_size != rec["size"] or safe_fs.sha256_file(p) != rec["sha256"]:
            bad.append((rel, "differs from what was issued"))
    return bad


def check_manifest(path, results_root, extra=None):
    """Set aside the manifest ``path`` when a file it vouches for is missing or differs.

    The manifest is renamed to ``*.stale`` (kept for inspection), so Snakemake
    sees its output missing and redoes the job, which remakes those files.
    ``extra()`` may return more problems (e.g. a register that is gone).

    Returns
    -------
    list of (file, problem)
    """
    path = Path(path)
    try:
        rec = json.loads(path.read_text())
        bad = files_differ(results_root, rec.get("files", {}))
    except FileNotFoundError:
        return []
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        bad = [(path.name, "unreadable manifest")]
    if extra is not None and not bad:
        bad = extra(rec)
    if bad:
        os.replace(path, path.with_name(path.name + ".stale"))
        for rel, why in bad[:5]:
            print(f"accelcal: {rel} {why}; redoing the job that made it", file=sys.stderr)
        if len(bad) > 5:
            print(f"accelcal: ... and {len(bad) - 5} more files", file=sys.stderr)
    return bad


# --------------------------------------------------------------------------- run lock
class RunLocked(RuntimeError):
    """Another run holds the results folder or the register."""


_HELD = {}


def lock_run(paths, what):
    """Take an exclusive lock on each lock file in ``paths`` for the life of this process.

    POSIX record locks (``fcntl.lockf``): released by the kernel when the
    process ends, however it ends (no stale lock after a kill), and honoured
    over NFS.  A lock held by another run raises :class:`RunLocked` naming it.
    """
    for p, label in zip(paths, what):
        p = Path(p)
        if str(p) in _HELD:
            continue
        p.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(p, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = ""
            try:
                holder = os.pread(fd, 500, 0).decode(errors="replace").strip()
            except OSError:
                pass
            os.close(fd)
            if e.errno in (errno.EACCES, errno.EAGAIN):
                raise RunLocked(f"{label} {p.parent} is in use by another run "
                                f"({holder or 'unknown'}"
                                f"); this run is refused: wait until it ends, then start "
                                "again") from None
            raise
        info = f"pid {os.getpid()} on {socket.gethostname()} since " \
               f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}"
        os.ftruncate(fd, 0)
        os.pwrite(fd, info.encode(), 0)
        _HELD[str(p)] = fd
    return list(_HELD)
