"""Per-serial stamps: skip a serial whose inputs, settings and software are unchanged.

Snakemake reruns a whole batch job (``batch.serials_per_job`` serials) when
anything of the batch changes -- a serial appended to lot.yaml, a touched
file, an output set aside by its manifest check.  The stamp lets the rerun
batch skip, for the cost of hashing its files, every serial that would come
out the same:

``results/<lot>/<serial>/.stamp.json`` holds

* ``stamp``: sha256 over the serial's lot.yaml entry, the lot-level fields of
  lot.yaml (everything but the serial list), the configuration fingerprint
  (:func:`accelcal.run.fingerprint.run_config_sha256`: all settings but paths, job
  sizes and trends), the software version, the code fingerprint
  (:func:`accelcal.run.fingerprint.code_sha256`: the package sources and templates)
  and the relative name and sha256 of every file under the serial's archive
  folder (:func:`accelcal.run.fingerprint.serial_stamp`);
* ``status``: the serial's entry of the chunk status (accepted or rejected);
* ``outputs``: sha256 of results.json and certificate.pdf as written.

A serial is skipped only when the stamp matches *and* its outputs are still
there with those hashes.  The stamp is deleted before a serial is processed
and written after its outputs, so an interrupted run never leaves a stamp
that vouches for missing or partial outputs.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..archive.safe_fs import sha256_file
from . import fingerprint

STAMP_NAME = ".stamp.json"
OUTPUTS = ("results.json", "certificate.pdf")

#: the stamp and the configuration hash it takes live in :mod:`accelcal.run.fingerprint`
#: (one rule for every hash of a run); kept here under the names the stamps use
serial_stamp = fingerprint.serial_stamp
config_fingerprint = fingerprint.run_config_sha256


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


TWINS_NAME = fingerprint.TWINS_NAME


def incoming_twins(out_dir, serial):
    """The serials of the lot whose data files were found to be copies of this serial's,
    as the issue job recorded them (``results/<lot>/<serial>/.twins.json``), or None.

    Written by :func:`accelcal.run.issue_job.issue_run` when a serial processed later found
    a copy of this one that this serial's own certificate does not flag (the copy
    check of a serial only sees the serials that exist when it runs); it enters the
    serial's stamp, so the next run processes the serial again and flags the copy.
    """
    try:
        v = json.loads((Path(out_dir) / serial / TWINS_NAME).read_text())
    except (OSError, ValueError):
        return None
    return sorted(str(x) for x in v) if isinstance(v, list) else None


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
