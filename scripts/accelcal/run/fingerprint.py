"""Every fingerprint of a run: configuration, software, inputs.  One place, one rule each.

Used alike by the workflow (``workflow/rules/common.smk``: the params that decide
a rerun), the plan (:mod:`accelcal.run.batches`), the per-serial stamps
(:mod:`accelcal.run.stamps`) and the batch driver (:mod:`accelcal.run.batch_job`:
``provenance`` of results.json, the register's re-verifications).

* **Configuration**: :data:`LOCATION_KEYS` only locate files, size jobs or
  drive the cross-lot trends; they enter no hash, so a rerun into another
  results folder, with other job sizes or trend settings, gives byte-identical
  outputs and reprocesses nothing.  ``register.path`` (:data:`LOCATION_SUBKEYS`)
  locates the register: it is not part of a certificate's statement
  (:func:`config_sha256`, ``provenance.config_sha256`` of results.json) but it
  does decide a rerun (:func:`run_config_sha256`: the serials' stamps and the
  jobs' params), because the register picks each serial's revision.
* **Software**: :func:`software_version` (the VERSION file, never ``git
  describe``), :func:`code_sha256` (package sources and templates: what ran,
  recorded by the register) and :func:`templates_sha256` (the certificate's
  templates, part of the statement); each computed once per process.
* **Inputs**: :func:`files_fingerprint` (name, size, mtime of a batch's files:
  cheap, at DAG time), :func:`serial_stamp` (content hashes of one serial's
  files with its lot.yaml entry, lot fields, configuration and software),
  :func:`plan_fingerprint` (what the lot summaries depend on besides the
  manifests) and :func:`lot_reader_sha256` (the code that reads lot.yaml: key of
  the plan cache).
"""
from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

from ..archive import lot_reader, safe_fs

#: the repository (the package is installed in editable mode: sources, templates and
#: the VERSION file stay where they are, docs/architecture.md)
ROOT = Path(__file__).resolve().parents[3]

#: top-level configuration keys that cannot change any serial's results: paths, job
#: sizes, and the trends across lots (they rerun only the issue job, which writes them)
LOCATION_KEYS = ("archive", "results", "batch", "trends")
#: the issue job's record of later copies of a serial, ``results/<lot>/<serial>/.twins.json``
#: (:func:`accelcal.run.stamps.incoming_twins`): in the serial's stamp and its batch's fingerprint
TWINS_NAME = ".twins.json"
#: modules of the package that are not product code (relative to scripts/accelcal): the
#: simulator of test archives (a command) and its truth tables, outside :func:`code_sha256`
NOT_PRODUCT = ("simulate.py", "simulate_model.py", "simulate_thermal.py", "simulate_truth.py")
#: keys inside a statement-relevant section that only locate a file
LOCATION_SUBKEYS = {"register": ("path",)}


def statement_config(cfg):
    """The configuration without its location keys (what a certificate's method depends on).

    Parameters
    ----------
    cfg : dict
        Configuration.

    Returns
    -------
    dict
        A new dict without :data:`LOCATION_KEYS` and :data:`LOCATION_SUBKEYS`.
    """
    body = {k: v for k, v in cfg.items() if k not in LOCATION_KEYS}
    for section, keys in LOCATION_SUBKEYS.items():
        if isinstance(body.get(section), dict):
            body[section] = {k: v for k, v in body[section].items() if k not in keys}
    return body


def config_sha256(cfg):
    """sha256 (hex) of the canonical JSON of :func:`statement_config` (results.json).

    Parameters
    ----------
    cfg : dict
        Configuration.

    Returns
    -------
    str
        Hex sha256.
    """
    return _sha256_json(statement_config(cfg))


def run_config_sha256(cfg):
    """sha256 (hex) of the configuration without :data:`LOCATION_KEYS` (stamps, params).

    The statement's settings and the register's location: another register
    may hold other revisions, so the serials are processed against it again.

    Returns
    -------
    str
        Hex sha256.

    Parameters
    ----------
    cfg : dict
        Configuration.
    """
    return _sha256_json({k: v for k, v in cfg.items() if k not in LOCATION_KEYS})


def _sha256_json(obj):
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


@functools.cache
def software_version():
    """``accelcal <VERSION>``: the version file of the package (never ``git describe``).

    What the checkout looks like (a commit that changes README.md, uncommitted
    edits) does not enter results or certificates; the code that ran is
    identified by :func:`code_sha256`, recorded in the register.

    Returns
    -------
    str
        ``accelcal <VERSION>``.
    """
    return "accelcal " + (ROOT / "VERSION").read_text().strip()


@functools.cache
def code_sha256():
    """sha256 over the product's sources and the templates (relative names and bytes).

    Every module of the package, sub-packages included, except the simulator
    (:data:`NOT_PRODUCT`: a command that writes test archives, never run by a job).

    Returns
    -------
    str
        Hex sha256.
    """
    h = hashlib.sha256()
    files = product_sources()
    files += sorted(p for p in (ROOT / "templates").rglob("*") if p.is_file())
    for p in files:
        rel = p.relative_to(ROOT).as_posix()
        h.update(f"{rel}\0{safe_fs.sha256_file(p)}\n".encode())
    return h.hexdigest()


def product_sources():
    """The product's Python sources: every ``*.py`` under scripts/accelcal, recursively.

    Returns
    -------
    list of pathlib.Path
        Sorted by path; the simulator (:data:`NOT_PRODUCT`) left out.
    """
    pkg = ROOT / "scripts" / "accelcal"
    return sorted(p for p in pkg.rglob("*.py")
                  if p.relative_to(pkg).as_posix() not in NOT_PRODUCT)


@functools.cache
def templates_sha256():
    """:func:`accelcal.issuance.cert_render.templates_sha256`, once per process.

    Returns
    -------
    str
        Hex sha256.
    """
    from ..issuance import cert_render

    return cert_render.templates_sha256()


@functools.cache
def lot_reader_sha256():
    """sha256 of the code that reads lot.yaml and makes the plan (key of the plan cache).

    Returns
    -------
    str
        Hex sha256 over the modules of :mod:`accelcal.archive` and
        :mod:`accelcal.run.batches` (names and bytes) and the lot schema
        (workflow/schemas/lot.schema.yaml: what it accepts changes the plan).
    """
    h = hashlib.sha256()
    pkg = Path(__file__).resolve().parents[1]
    for p in sorted((pkg / "archive").glob("*.py")) + [pkg / "run" / "batches.py"]:
        h.update(p.relative_to(pkg).as_posix().encode() + b"\0" + p.read_bytes())
    h.update((pkg.parents[1] / "workflow" / "schemas" / "lot.schema.yaml").read_bytes())
    return h.hexdigest()


def files_fingerprint(groups):
    """sha256 over name, size and mtime of every file of the serials of a batch.

    ``groups``: :func:`accelcal.run.batches.batch_groups`.  Any edit, addition,
    removal or touch of a file reruns the batch job; the per-serial stamps
    (content hashes) then decide which serials are processed.

    Returns
    -------
    str
        Hex sha256.

    Parameters
    ----------
    groups : list of dict
        :func:`accelcal.run.batches.batch_groups` of a batch.
    """
    h = hashlib.sha256()
    for g in groups:
        lot_dir = Path(g["lot_dir"])
        for e in g["entries"]:
            root = lot_dir / e["serial"]
            # lstat, iterative, bounded depth: no link followed, no FIFO opened; one
            # lstat an entry (the walk's), names relative to the lot folder as relpath
            # gives them (tests/test_fingerprint.py compares with the plain walk)
            for _p, rel, _kind, st in safe_fs.walk_tree_stat(root, hidden=True):
                if st is None:
                    continue
                h.update(f"{g['lot_index']}\0{e['serial']}/{rel}\0{st.st_size}\0"
                         f"{st.st_mtime_ns}\n".encode(errors="surrogateescape"))
            # the issue job's record of later copies of this serial (TWINS_NAME): a new
            # or changed one reruns the batch
            st = safe_fs.lstat_kind(Path(g["out_dir"]) / e["serial"] / TWINS_NAME)[1] \
                if g.get("out_dir") else None
            if st is not None:
                h.update(f"{g['lot_index']}\0{e['serial']}\0twins\0{st.st_size}\0"
                         f"{st.st_mtime_ns}\n".encode(errors="surrogateescape"))
    return h.hexdigest()


def plan_fingerprint(p):
    """sha256 of what the lot summaries depend on besides the batch manifests.

    Parameters
    ----------
    p : dict
        The plan (:func:`accelcal.run.batches.plan`).

    Returns
    -------
    str
        Hex sha256.
    """
    body = [{k: lot[k] for k in ("dir", "folder", "error", "fields", "names", "rejects",
                                 "warnings")} for lot in p["lots"]]
    return _sha256_json(body)


def serial_stamp(lot_dir, meta, entry, cfg_sha, version, twins=None):
    """The stamp (hex sha256) of one serial's inputs, settings and software.

    Over the serial's lot.yaml ``entry``, the lot-level fields of ``meta``
    (:func:`accelcal.archive.lot_reader.lot_fields`), ``cfg_sha`` (:func:`run_config_sha256`),
    ``version``, :func:`code_sha256` and the relative name and sha256 of every
    entry under the serial's archive folder (:func:`accelcal.archive.safe_fs.serial_files`:
    no link followed, only regular files within the size limit opened).

    Returns
    -------
    str
        Hex sha256.

    Parameters
    ----------
    lot_dir : path
        The lot's archive folder.
    meta : dict
        Validated lot.yaml.
    entry : dict
        The serial's lot.yaml entry.
    cfg_sha : str
        :func:`run_config_sha256`.
    version : str
        Software version.
    twins : list of str, optional
        The issue job's record of later copies (:func:`accelcal.run.stamps.incoming_twins`).
    """
    h = hashlib.sha256()
    h.update(json.dumps({"entry": entry, "lot": lot_reader.lot_fields(meta),
                         "config_sha256": cfg_sha, "software_version": version,
                         "code_sha256": code_sha256()},
                        sort_keys=True, default=str).encode())
    for rel, sha in safe_fs.serial_files(lot_dir, entry["serial"]):
        h.update(f"\n{rel}\0{sha}".encode())
    if twins is not None:   # the issue job's record of later copies (stamps.incoming_twins)
        h.update(("\ntwins\0" + json.dumps(twins)).encode())
    return h.hexdigest()
