"""Per-serial stamps: skip a serial whose inputs, settings and software are unchanged.

Snakemake reruns a whole batch job (``batch.serials_per_job`` serials) when
anything of the batch changes -- a serial appended to lot.yaml, a touched
file, an output set aside by its manifest check.  The stamp lets the rerun
batch skip, for the cost of hashing its files, every serial that would come
out the same:

``results/<lot>/<serial>/.stamp.json`` holds

* ``stamp``: sha256 over the serial's lot.yaml entry, the lot-level fields of
  lot.yaml (everything but the serial list), the configuration fingerprint
  (:func:`config_fingerprint`: all settings but paths and job sizes), the code
  fingerprint (:func:`code_sha256`: the package sources and templates) and
  the relative name and sha256 of every file under the serial's archive folder;
* ``status``: the serial's entry of the chunk status (accepted or rejected);
* ``outputs``: sha256 of results.json and certificate.pdf as written.

A serial is skipped only when the stamp matches *and* its outputs are still
there with those hashes.  The stamp is deleted before a serial is processed
and written after its outputs, so an interrupted run never leaves a stamp
that vouches for missing or partial outputs.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from .archive import lot_fields as archive_lot_fields
from .archive import serial_files as archive_serial_files
from .archive import sha256_file

STAMP_NAME = ".stamp.json"
OUTPUTS = ("results.json", "certificate.pdf")
ROOT = Path(__file__).resolve().parents[2]

_CODE_SHA = None


def code_sha256():
    """sha256 over the package sources and the templates (names and bytes), cached."""
    global _CODE_SHA
    if _CODE_SHA is None:
        h = hashlib.sha256()
        files = sorted((ROOT / "scripts" / "accelcal").glob("*.py"))
        files += sorted(p for p in (ROOT / "templates").rglob("*") if p.is_file())
        for p in files:
            rel = p.relative_to(ROOT).as_posix()
            h.update(f"{rel}\0{sha256_file(p)}\n".encode())
        _CODE_SHA = h.hexdigest()
    return _CODE_SHA


#: configuration keys that do not change any serial's results (paths, job sizes)
CONFIG_KEYS_IGNORED = ("archive", "results", "batch", "trends")   # trends: across lots only


def config_fingerprint(cfg):
    """sha256 of the configuration without the keys that cannot change results."""
    rest = {k: v for k, v in cfg.items() if k not in CONFIG_KEYS_IGNORED}
    return hashlib.sha256(json.dumps(rest, sort_keys=True, default=str).encode()).hexdigest()


def serial_files(lot_dir, serial):
    """Every entry under the serial's archive folder: sorted [(relative name, sha256 or kind)].

    :func:`accelcal.archive.serial_files`: links are not followed and only regular
    files within the size limit are opened, so a FIFO or a link to /dev/zero in the
    archive cannot hang the stamp.
    """
    return archive_serial_files(lot_dir, serial)


def serial_stamp(lot_dir, meta, entry, cfg_sha, version):
    """The stamp (hex sha256) of one serial's inputs, settings and software.

    ``cfg_sha`` should be :func:`config_fingerprint` of the configuration.
    """
    lot_fields = archive_lot_fields(meta)
    h = hashlib.sha256()
    h.update(json.dumps({"entry": entry, "lot": lot_fields, "config_sha256": cfg_sha,
                         "software_version": version, "code_sha256": code_sha256()},
                        sort_keys=True, default=str).encode())
    for rel, sha in serial_files(lot_dir, entry["serial"]):
        h.update(f"\n{rel}\0{sha}".encode())
    return h.hexdigest()


def load_current(out_dir, serial, stamp):
    """The recorded status when the stamp matches and the outputs are intact, else None."""
    sdir = Path(out_dir) / serial
    try:
        rec = json.loads((sdir / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("stamp") != stamp or "status" not in rec:
        return None
    outputs = rec.get("outputs", {})
    for name in OUTPUTS:
        p = sdir / name
        if name in outputs:
            if not p.is_file() or sha256_file(p) != outputs[name]:
                return None
        elif p.exists():
            return None
    return rec["status"]


def clear(out_dir, serial):
    """Remove a serial's stamp (before it is processed again)."""
    try:
        (Path(out_dir) / serial / STAMP_NAME).unlink()
    except FileNotFoundError:
        pass


def record(out_dir, serial, stamp, status, write):
    """Write the stamp after the outputs; ``write(path, bytes)`` writes atomically."""
    sdir = Path(out_dir) / serial
    outputs = {name: sha256_file(sdir / name) for name in OUTPUTS if (sdir / name).is_file()}
    rec = {"stamp": stamp, "status": status, "outputs": outputs}
    write(sdir / STAMP_NAME, (json.dumps(rec, indent=1, sort_keys=True, default=str)
                              + "\n").encode())
