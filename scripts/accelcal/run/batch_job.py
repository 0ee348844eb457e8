"""Batch driver: a batch of serials (across lots) per process.

Snakemake calls :func:`run_batch` once per batch of ``batch.serials_per_job``
serials, possibly of several lots (so a 500-serial archive starts ~10
interpreters, not thousands, however it is grouped into lots).  Each serial is
independent: bad data rejects it (reasons in its status) and never stops the
others; a software or machine fault fails the job after the other serials
(:class:`~accelcal.run.job_files.SoftwareFault`).  Outputs are written atomically;
the archive is only ever read.
"""
from __future__ import annotations

import contextlib
import gc
import hashlib
import json
import sys
import time
import traceback
from pathlib import Path

from ..archive import copy_check, safe_fs
from ..ingest.csv_tables import InputError
from ..issuance import issued_json, lot_compensation
from ..science import results_json
from . import fingerprint
from .job_files import SoftwareFault, atomic_write, atomic_write_all, json_bytes

#: Coefficients of a serial's status and lot-summary row (their CSV columns in this order).
SUMMARY_KEYS = ("K1", "k0", "k2", "k3", "deltaO", "deltaP", "betaT1", "betaT2", "lambdaT1",
                "lambdaT2", "k0L", "k1")


def summary_values(coefficients):
    """The lot-summary fields of a serial's status.

    Parameters
    ----------
    coefficients : dict
        results.json ``coefficients`` (each ``value``, ``U``, ``k``,
        ``coverage_interval`` in its unit, :data:`accelcal.science.results_json.COEFF_UNITS`).

    Returns
    -------
    dict
        ``key``: {name: value} of :data:`SUMMARY_KEYS` (the CSV's columns);
        ``key_uncertainty``: {name: {"U", "k", "coverage_interval"}}, so that the summary
        page rounds each value as its certificate does.
    """
    c = coefficients
    return {"key": {k: c[k]["value"] for k in SUMMARY_KEYS if k in c},
            "key_uncertainty": {k: {"U": c[k].get("U"), "k": c[k].get("k"),
                                    "coverage_interval": c[k].get("coverage_interval")}
                                for k in SUMMARY_KEYS if k in c}}


def _embedded(pdf_bytes, name):
    """Bytes of the attachment ``name`` of a PDF (None when absent or unreadable)."""
    from ..issuance import cert_pdf

    try:
        return cert_pdf.pdf_attachments(pdf_bytes).get(name, (None,))[0]
    except Exception:  # noqa: BLE001 - unreadable PDF: it is not the issued one anyway
        return None


def _previous(register, supersedes):
    """``{"certificate_id", "pdf_sha256"}`` of the certificate ``supersedes`` names, from
    the register (the DCC's previousReport), or None."""
    if not supersedes or register is None:
        return None
    e = register.get(supersedes)
    return None if e is None else {"certificate_id": e["certificate_id"],
                                   "pdf_sha256": e["pdf_sha256"]}


def process_one(lot_dir, out_dir, meta, serial_entry, cfg, version, cfg_sha, register=None):
    """Process one serial; returns its status dict for the batch manifest.

    The revision is chosen against the register's current entry of the serial
    (``register`` read-only, or None: revision 1):

    * same statement (:func:`accelcal.issuance.register.content_sha256`) as the current
      entry: the issued certificate is kept -- left as it is when the file on
      disk has the registered sha256 (results.json restored from the copy
      embedded in it), remade byte-identically otherwise (rendered as the
      issuing software version); ``issue.action`` "kept" / "restored".  Only
      when the remade file cannot be byte-identical (another renderer) is a new
      revision issued ("reissued");
    * another statement (or no entry): the next revision, "issued";
    * the current entry is withdrawn (the serial was rejected since): the next
      revision, "issued", also for the same statement -- a withdrawn certificate
      never comes back under its own id.

    Nothing is written to the register here (one writer per run:
    :func:`accelcal.run.issue_job.register_statuses`).

    Parameters
    ----------
    lot_dir, out_dir : path
        The lot's archive folder and its results folder.
    meta : dict
        Validated lot.yaml (:func:`accelcal.archive.lot_reader.read_lot`).
    serial_entry : dict
        The serial's lot.yaml entry.
    cfg : dict
        Configuration.
    version, cfg_sha : str
        Software version and configuration hash of the statement.
    register : accelcal.issuance.register.Register, optional
        Read-only register (None: every serial is revision 1).

    Returns
    -------
    dict
        The serial's status: ``status`` "accepted", ``certificate_id``, ``revision``,
        ``supersedes``, ``verdict``, ``flags``, ``key`` values, ``notes``, ``twins`` and
        ``issue`` (action, hashes, issue date, versions).
    """
    from ..issuance import dcc, report
    from ..issuance.register import content_sha256
    from .serial import calibrate

    serial, lot = serial_entry["serial"], meta["lot"]
    dcc.check(meta, cfg)            # the config has what the DCC needs: checked first
    out = calibrate(lot_dir, meta, serial_entry, cfg, version, cfg_sha)   # the record
    res0 = out.results
    content_sha = content_sha256(res0)
    cur = None if register is None else register.current(lot, serial)
    pdf_path, res_path, dcc_path = (Path(out_dir) / serial / f for f in (
        "certificate.pdf", "results.json", dcc.FILE_NAME))
    action, pdf, rbytes = None, None, None

    def render(res):
        """results.json, DCC and PDF bytes of ``res`` (the DCC embedded before signing)."""
        rb = json_bytes(res)
        xml = dcc.build(res, meta, cfg, _previous(register, res["supersedes"]), content_sha)
        return rb, xml, report.certificate_pdf(res, out, meta, cfg, rb, content_sha, xml)

    cur, legacy = _legacy(cur, res0, content_sha)
    if cur is not None and not cur.get("withdrawn_utc") and cur["content_sha256"] == content_sha:
        rev, supersedes = cur["revision"], cur["supersedes"]
        issued_by = cur.get("software_version") or version
        res = issued_json.with_ids(res0, lot, serial, rev, supersedes, issued_by)
        on_disk = pdf_path.read_bytes() if pdf_path.is_file() else None
        if on_disk is not None and hashlib.sha256(on_disk).hexdigest() == cur["pdf_sha256"]:
            action, pdf = "kept", on_disk
            # the issued files are the ones embedded in the issued PDF
            rbytes = _embedded(on_disk, "results.json") or json_bytes(res)
            xml = _embedded(on_disk, dcc.FILE_NAME) or dcc.build(
                res, meta, cfg, _previous(register, supersedes), content_sha)
        else:
            rbytes, xml, pdf = render(res)
            if hashlib.sha256(pdf).hexdigest() == cur["pdf_sha256"]:
                action = "restored"
            else:  # the issued file is gone and this software cannot remake it
                action = "reissued"
                rev, supersedes = cur["revision"] + 1, cur["certificate_id"]
    else:
        rev, supersedes = (1, None) if cur is None else (cur["revision"] + 1,
                                                          cur["certificate_id"])
        action = "issued"
    if pdf is None or action == "reissued":
        res = issued_json.with_ids(res0, lot, serial, rev, supersedes)
        rbytes, xml, pdf = render(res)
    writes = [] if action == "kept" else [(pdf_path, pdf)]
    for path, data in ((res_path, rbytes), (dcc_path, xml)):
        if not path.is_file() or path.read_bytes() != data:
            writes.append((path, data))
    atomic_write_all(writes)
    issued = json.loads(rbytes)
    return _accepted(lot_dir, meta, serial, rev, supersedes, res, issued, out.notes, {
        "action": action, "lot": lot, "content_sha256": content_sha,
        "pdf_sha256": hashlib.sha256(pdf).hexdigest(),
        "dcc_sha256": hashlib.sha256(xml).hexdigest(),
        "issue_date": report.issue_date(meta, cfg),
        "software_version": issued["provenance"]["software_version"],
        "verified_with": version, "legacy_content_sha256": legacy})


def _legacy(cur, res0, content_sha):
    """(current entry, legacy hash): an entry registered by a version whose content hash
    covered the software fields has the same statement; its entry is read with this
    version's hash, the old one returned to be replaced in the register (else None)."""
    from ..issuance.register import legacy_content_sha256

    if cur is not None and cur["content_sha256"] != content_sha and cur.get("software_version") \
            and legacy_content_sha256(res0, cur["software_version"]) == cur["content_sha256"]:
        return {**cur, "content_sha256": content_sha}, cur["content_sha256"]
    return cur, None


def _accepted(lot_dir, meta, serial, rev, supersedes, res, issued, notes, issue):
    """The batch-manifest status of an accepted serial (:func:`process_one`)."""
    from ..issuance.register import certificate_id

    c = issued["coefficients"]
    verdicts = [v["verdict"] for v in issued.get("conformity", [])]
    overall = "fail" if "fail" in verdicts else "inconclusive" if "inconclusive" in verdicts \
        else "pass"
    return {"serial": serial, "status": "accepted",
            "certificate_id": certificate_id(meta["lot"], serial, rev), "revision": rev,
            # the other serials whose data files are copies of this one's (record_twins)
            "twins": copy_check.identical_serials(lot_dir, meta, serial),
            # the statement's verdict (issue 11: "partial" when something is not assessed)
            "supersedes": supersedes, "verdict": res.get("conformity_statement", {}).get(
                "verdict", overall),
            "flags": [f["code"] for f in res.get("quality_flags", [])],
            **summary_values(c),
            "notes": list(notes),
            # lot-compensation.csv (issue 24), written by the issue job
            "compensation": lot_compensation.status_block(issued.get("compensation")),
            "issue": issue}


_GC_FROZEN = False


@contextlib.contextmanager
def _gc_paused():
    """Cyclic GC off while one serial is processed, on again after it.

    A certificate render allocates ~10^6 long-lived objects (boxes, styles);
    the generational collector kept re-scanning them (~9 % of a serial).
    Reference cycles made during the serial are left to the collector, which
    runs again as soon as allocations resume after it.
    After the first serial the objects alive then (modules, caches, fonts) are
    moved out of the collector's sight with ``gc.freeze``, once per process.
    """
    global _GC_FROZEN
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
        if not _GC_FROZEN:
            gc.collect()
            gc.freeze()
            _GC_FROZEN = True


def _open_read_only(cfg, results_root):
    """The register for reading (revisions), or None when disabled or not yet created."""
    from ..issuance import register as reg

    if not cfg.get("register", {}).get("enabled", True):
        return None
    return reg.open_register(cfg, Path(results_root) / "_", readonly=True)


def run_batch(groups, cfg, results_root, progress=None, log=None):
    """Process the serials of a batch (possibly of several lots); return the manifest.

    A serial whose stamp (:mod:`accelcal.run.stamps`: inputs, lot.yaml entry and
    lot fields, config, version and code) matches the one recorded with its
    outputs is not processed again.  Bad data rejects the serial (its reasons in
    its status).  Any other exception -- a software or machine fault, a full
    disk included -- is written with its traceback to ``log`` (default stderr),
    the other serials are still processed, and :class:`SoftwareFault` is raised
    at the end: no manifest, nothing registered, the job fails and the next run
    retries the serial (it has no stamp).

    Parameters
    ----------
    groups : list of dict
        ``{"lot_dir", "out_dir", "fields", "entries"}`` per lot: the lot-level fields
        of lot.yaml and the batch's entries (:func:`accelcal.run.batches.batch_groups`;
        lot.yaml is not read again).
    cfg : dict
        Configuration.
    results_root : path
        The results folder.
    progress : callable, optional
        ``progress(i, n, serial, status, skipped)`` after each serial.
    log : file, optional
        Where progress and faults are written (default stderr).

    Returns
    -------
    dict
        ``groups`` (per lot: ``out_dir`` relative to the results root and the
        serials' statuses) and ``files`` ({path relative to the results root:
        :func:`accelcal.run.batches.file_record`} of every output vouched for).
    """
    from . import batches, malloc_tuning, stamps

    malloc_tuning.keep_freed_memory()       # the Monte Carlo's arrays, batch after batch
    log = log or sys.stderr
    t_start, c_start = time.perf_counter(), time.process_time()
    run = {"cfg": cfg, "version": fingerprint.software_version(),
           "cfg_sha": fingerprint.config_sha256(cfg),       # the statement's (results.json)
           "cfg_fp": fingerprint.run_config_sha256(cfg),    # what decides a rerun (the stamps)
           "reuse": cfg.get("batch", {}).get("reuse_unchanged", True)}
    results_root = Path(results_root)
    register = run["register"] = _open_read_only(cfg, results_root)
    faults, manifest = [], {"groups": [], "files": {}}
    n = sum(len(g["entries"]) for g in groups)
    i = n_skipped = 0
    try:
        for g in groups:
            lot_dir, out_dir = Path(g["lot_dir"]), Path(g["out_dir"])
            sha = safe_fs.sha256_file(lot_dir / "lot.yaml")
            meta = {**g["fields"], "serials": g["entries"], "_sha256": sha,
                    "_data_serials": g.get("data_serials")}
            statuses = []
            for entry in g["entries"]:
                i += 1
                name = entry["serial"]
                st, skipped = _serial_status(lot_dir, out_dir, meta, entry, run, log, faults)
                if st is None:
                    continue                        # a fault: reported, the job fails below
                n_skipped += skipped
                statuses.append(st)
                if st["status"] == "accepted":
                    for f in stamps.OUTPUTS:
                        p = out_dir / name / f
                        manifest["files"][p.relative_to(results_root).as_posix()] = \
                            batches.file_record(p)
                print(f"[{meta['lot']}] {i}/{n} {name}: {st['status']}"
                      + (" (unchanged, not reprocessed)" if skipped else ""), file=log,
                      flush=True)
                if progress is not None:
                    progress(i, n, name, st["status"], skipped)
            manifest["groups"].append({"lot_dir": str(lot_dir), "lot": meta["lot"],
                                       "out_dir": out_dir.relative_to(results_root).as_posix(),
                                       "serials": results_json.clean(statuses)})
    finally:
        if register is not None:
            register.close()
    print(f"batch done: {n} serials ({n - n_skipped} processed, {n_skipped} unchanged, "
          f"{len(faults)} software faults) in {time.perf_counter() - t_start:.1f} s "
          f"({time.process_time() - c_start:.1f} s CPU)", file=log, flush=True)
    if faults:
        raise SoftwareFault(f"{len(faults)} serial(s) hit a software fault (tracebacks above; "
                            "nothing of this job is registered, the next run retries): "
                            + "; ".join(faults))
    return manifest


def _serial_status(lot_dir, out_dir, meta, entry, run, log, faults):
    """One serial of a batch: its recorded status when unchanged, else processed.

    ``run``: the batch's configuration, version, hashes, ``reuse`` and read-only
    ``register``.  Returns (status, skipped); (None, False) after a software fault,
    which is printed with its traceback to ``log`` and appended to ``faults``.
    """
    from . import stamps

    name = entry["serial"]
    stamp = fingerprint.serial_stamp(lot_dir, meta, entry, run["cfg_fp"], run["version"],
                                     stamps.incoming_twins(out_dir, name))
    st = stamps.load_current(out_dir, name, stamp) if run["reuse"] else None
    if st is not None and st["status"] == "accepted" and "issue" not in st:
        st = None  # recorded by a version without the register fields
    if st is not None:
        return st, True
    stamps.clear(out_dir, name)
    try:
        with _gc_paused():
            st = process_one(lot_dir, out_dir, meta, entry, run["cfg"], run["version"],
                             run["cfg_sha"], run["register"])
    except InputError as e:
        st = {"serial": name, "status": "rejected", "reasons": e.reasons}
    except Exception:  # noqa: BLE001 - a fault: reported, job fails in run_batch
        tb = traceback.format_exc()
        print(f"[{meta['lot']}] {name}: SOFTWARE FAULT (not a data problem; "
              f"retried by the next run):\n{tb}", file=log, flush=True)
        faults.append(f"{meta['lot']}/{name}: {tb.strip().splitlines()[-1]}")
        return None, False
    if st["status"] == "rejected":
        # a rejected serial has no results.json and no certificate
        for f in stamps.OUTPUTS:
            (out_dir / name / f).unlink(missing_ok=True)
    stamps.record(out_dir, name, stamp, results_json.clean(st), atomic_write)
    return st, False
