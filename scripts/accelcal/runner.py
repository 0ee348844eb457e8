"""Batch driver: a batch of serials (across lots) per process, then the run's issue job.

Snakemake calls :func:`run_batch` once per batch of ``batch.serials_per_job``
serials, possibly of several lots (so a 500-serial archive starts ~10
interpreters, not thousands, however it is grouped into lots), and
:func:`issue_run` once per run: the one writer of the register, then every
lot's summary.  Each serial is independent: bad data rejects it (reasons in its
status) and never stops the others; a software or machine fault fails the job
after the other serials (:class:`SoftwareFault`).  Outputs are written
atomically; the archive is only ever read.  :func:`run_chunk` and
:func:`lot_summary` do the same for one lot in one process (tests, tools).
"""
from __future__ import annotations

import contextlib
import csv
import gc
import hashlib
import io
import json
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from . import archive, fingerprint, lot_compensation, results_json
from .ingest import InputError


class SoftwareFault(RuntimeError):
    """A fault of the software or the machine (not of the data): the job must fail."""


@contextlib.contextmanager
def job_log(path):
    """A Snakemake job's log as ``sys.stderr`` for the job's life.

    A fault's traceback is written to the log before it is closed (issue 12: the
    log of a failed job says why), then the exception goes on and the job fails.
    """
    with open(path, "w") as log:
        sys.stderr = log
        try:
            yield log
        except BaseException:
            traceback.print_exc(file=log)
            raise
        finally:
            log.flush()
            sys.stderr = sys.__stderr__


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def atomic_write(path, data: bytes):
    """Write ``data`` to ``path`` via a temporary file and rename.

    The file gets the mode of an ordinarily created file (0666 less the umask),
    not mkstemp's 0600: certificates are meant to be read by others.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_all(items):
    """Write every ``(path, bytes)`` to a temporary file first, then rename them all.

    A full disk (or any write error) shows before any target is replaced: a
    certificate and its results.json are never left from two different runs.
    """
    staged = []
    try:
        for path, data in items:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            staged.append((tmp, path))
            os.fchmod(fd, _FILE_MODE)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise


def json_bytes(obj):
    """``json.dumps(obj, indent=1, allow_nan=False) + "\\n"`` as UTF-8 (ASCII) bytes.

    The same text as the standard library's encoder (which is pure Python when
    indenting: ≈ 3 ms for a results.json): one recursive pass that formats
    the scalars of each container in its own loop, with the library's own
    string escaper and ``float.__repr__`` / ``int.__repr__``.
    ``tests/test_fast_paths_overhead.py`` compares the two on random documents.
    """
    parts = []
    _json_value(obj, 0, parts)
    parts.append("\n")
    return "".join(parts).encode()


_json_str = json.encoder.encode_basestring_ascii    # ensure_ascii=True, as json.dumps
_INF = float("inf")


def _json_float(o):
    if o != o or o == _INF or o == -_INF:
        raise ValueError("Out of range float values are not JSON compliant: " + repr(o))
    return float.__repr__(o)


def _json_scalar(o):
    """JSON text of a scalar (the library's order of tests), or None for a container."""
    t = type(o)             # the exact common types first (no subclass to tell apart)
    if t is float:
        return _json_float(o)
    if t is str:
        return _json_str(o)
    if t is dict or t is list:
        return None
    if isinstance(o, str):
        return _json_str(o)
    if o is None:
        return "null"
    if o is True:
        return "true"
    if o is False:
        return "false"
    if isinstance(o, int):
        return int.__repr__(o)
    if isinstance(o, float):
        return _json_float(o)
    if isinstance(o, (list, tuple, dict)):
        return None
    raise TypeError(f"Object of type {o.__class__.__name__} is not JSON serializable")


def _json_key(k):
    if isinstance(k, str):
        return _json_str(k)
    if isinstance(k, float):
        return _json_str(_json_float(k))
    if k is True:
        return '"true"'
    if k is False:
        return '"false"'
    if k is None:
        return '"null"'
    if isinstance(k, int):
        return _json_str(int.__repr__(k))
    raise TypeError(f"keys must be str, int, float, bool or None, not {k.__class__.__name__}")


def _json_value(o, level, parts, _active=None):
    text = _json_scalar(o)
    if text is not None:
        parts.append(text)
        return
    if _active is None:
        _active = set()
    if not o:
        parts.append("{}" if isinstance(o, dict) else "[]")
        return
    if id(o) in _active:
        raise ValueError("Circular reference detected")
    _active.add(id(o))
    nl = "\n" + " " * (level + 1)
    sep = "," + nl
    is_dict = isinstance(o, dict)
    parts.append(("{" if is_dict else "[") + nl)
    first = True
    for item in o.items() if is_dict else o:
        if first:
            first = False
        else:
            parts.append(sep)
        if is_dict:
            parts.append(_json_key(item[0]))
            parts.append(": ")
            item = item[1]
        text = _json_scalar(item)
        if text is None:
            _json_value(item, level + 1, parts, _active)
        else:
            parts.append(text)
    parts.append("\n" + " " * level + ("}" if is_dict else "]"))
    _active.discard(id(o))


def _embedded_results(pdf_bytes):
    from . import certificate

    try:
        return certificate.pdf_attachments(pdf_bytes).get("results.json", (None,))[0]
    except Exception:  # noqa: BLE001 - unreadable PDF: it is not the issued one anyway
        return None


def process_one(lot_dir, out_dir, meta, serial_entry, cfg, version, cfg_sha, register=None):
    """Process one serial; returns its status dict for the batch manifest.

    The revision is chosen against the register's current entry of the serial
    (``register`` read-only, or None: revision 1):

    * same statement (:func:`accelcal.register.content_sha256`) as the current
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
    :func:`register_statuses`).
    """
    from . import report
    from .register import certificate_id, content_sha256, legacy_content_sha256
    from .serial import calibrate

    serial, lot = serial_entry["serial"], meta["lot"]
    out = calibrate(lot_dir, meta, serial_entry, cfg, version, cfg_sha)   # the record
    res0 = out.results
    content_sha = content_sha256(res0)
    cur = None if register is None else register.current(lot, serial)
    sdir = Path(out_dir) / serial
    pdf_path, res_path = sdir / "certificate.pdf", sdir / "results.json"
    action, pdf, rbytes, legacy = None, None, None, None
    if cur is not None and cur["content_sha256"] != content_sha and cur.get("software_version") \
            and legacy_content_sha256(res0, cur["software_version"]) == cur["content_sha256"]:
        # registered by a version whose hash covered the software fields: same statement
        legacy = cur["content_sha256"]
        cur = {**cur, "content_sha256": content_sha}
    if cur is not None and not cur.get("withdrawn_utc") and cur["content_sha256"] == content_sha:
        rev, supersedes = cur["revision"], cur["supersedes"]
        issued_by = cur.get("software_version") or version
        res = results_json.with_ids(res0, lot, serial, rev, supersedes, issued_by)
        on_disk = pdf_path.read_bytes() if pdf_path.is_file() else None
        if on_disk is not None and hashlib.sha256(on_disk).hexdigest() == cur["pdf_sha256"]:
            action, pdf = "kept", on_disk
            rbytes = _embedded_results(on_disk) or json_bytes(res)
        else:
            rbytes = json_bytes(res)
            pdf = report.certificate_pdf(res, out, meta, cfg, rbytes, content_sha)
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
        res = results_json.with_ids(res0, lot, serial, rev, supersedes)
        rbytes = json_bytes(res)
        pdf = report.certificate_pdf(res, out, meta, cfg, rbytes, content_sha)
    cid = certificate_id(lot, serial, rev)
    writes = [] if action == "kept" else [(pdf_path, pdf)]
    if not res_path.is_file() or res_path.read_bytes() != rbytes:
        writes.append((res_path, rbytes))
    atomic_write_all(writes)
    issued = json.loads(rbytes)
    c = issued["coefficients"]
    verdicts = [v["verdict"] for v in issued.get("conformity", [])]
    overall = "fail" if "fail" in verdicts else "inconclusive" if "inconclusive" in verdicts \
        else "pass"
    return {"serial": serial, "status": "accepted", "certificate_id": cid, "revision": rev,
            # the other serials whose data files are copies of this one's (record_twins)
            "twins": archive.identical_serials(lot_dir, meta, serial),
            # the statement's verdict (issue 11: "partial" when something is not assessed)
            "supersedes": supersedes, "verdict": res.get("conformity_statement", {}).get(
                "verdict", overall),
            "flags": [f["code"] for f in res.get("quality_flags", [])],
            "key": {k: c[k]["value"] for k in ("K1", "k0", "k2", "k3", "deltaO", "deltaP",
                                              "betaT1", "betaT2", "lambdaT1", "lambdaT2",
                                              "k0L", "k1") if k in c},
            "notes": list(out.notes),
            # lot-compensation.csv (issue 24), written by the issue job
            "compensation": lot_compensation.status_block(issued.get("compensation")),
            "issue": {"action": action, "lot": lot, "content_sha256": content_sha,
                      "pdf_sha256": hashlib.sha256(pdf).hexdigest(),
                      "issue_date": report.issue_date(meta, cfg),
                      "software_version": issued["provenance"]["software_version"],
                      "verified_with": version, "legacy_content_sha256": legacy}}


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
    from . import register as reg

    if not cfg.get("register", {}).get("enabled", True):
        return None
    return reg.open_register(cfg, Path(results_root) / "_", readonly=True)


def run_batch(groups, cfg, results_root, progress=None, log=None):
    """Process the serials of a batch (possibly of several lots); return the manifest.

    ``groups``: list of ``{"lot_dir", "out_dir", "fields", "entries"}`` (the
    lot-level fields of lot.yaml and this batch's serial entries of the lot,
    from :func:`accelcal.batches.batch_groups`): lot.yaml is not read again.

    A serial whose stamp (:mod:`accelcal.stamps`: inputs, lot.yaml entry and
    lot fields, config, version and code) matches the one recorded with its
    outputs is not processed again.  Bad data rejects the serial (its reasons in
    its status).  Any other exception -- a software or machine fault, a full
    disk included -- is written with its traceback to ``log`` (default stderr),
    the other serials are still processed, and :class:`SoftwareFault` is raised
    at the end: no manifest, nothing registered, the job fails and the next run
    retries the serial (it has no stamp).

    Returns
    -------
    dict
        ``groups`` (per lot: ``out_dir`` relative to the results root and the
        serials' statuses) and ``files`` ({path relative to the results root:
        :func:`accelcal.batches.file_record`} of every output vouched for).
    """
    from . import batches, stamps

    log = log or sys.stderr
    t_start, c_start = time.perf_counter(), time.process_time()
    version = fingerprint.software_version()
    cfg_sha = fingerprint.config_sha256(cfg)       # the statement's (results.json)
    cfg_fp = fingerprint.run_config_sha256(cfg)    # what decides a rerun (the stamps)
    reuse = cfg.get("batch", {}).get("reuse_unchanged", True)
    results_root = Path(results_root)
    register = _open_read_only(cfg, results_root)
    faults, manifest = [], {"groups": [], "files": {}}
    n = sum(len(g["entries"]) for g in groups)
    i = n_skipped = 0
    try:
        for g in groups:
            lot_dir, out_dir = Path(g["lot_dir"]), Path(g["out_dir"])
            sha = archive.sha256_file(lot_dir / "lot.yaml")
            meta = {**g["fields"], "serials": g["entries"], "_sha256": sha,
                    "_data_serials": g.get("data_serials")}
            statuses = []
            for entry in g["entries"]:
                i += 1
                name = entry["serial"]
                stamp = fingerprint.serial_stamp(lot_dir, meta, entry, cfg_fp, version,
                                                 stamps.incoming_twins(out_dir, name))
                st = stamps.load_current(out_dir, name, stamp) if reuse else None
                if st is not None and st["status"] == "accepted" and "issue" not in st:
                    st = None  # recorded by a version without the register fields
                skipped = st is not None
                n_skipped += skipped
                if not skipped:
                    stamps.clear(out_dir, name)
                    try:
                        with _gc_paused():
                            st = process_one(lot_dir, out_dir, meta, entry, cfg, version,
                                             cfg_sha, register)
                    except InputError as e:
                        st = {"serial": name, "status": "rejected", "reasons": e.reasons}
                    except Exception:  # noqa: BLE001 - a fault: reported, job fails below
                        tb = traceback.format_exc()
                        print(f"[{meta['lot']}] {name}: SOFTWARE FAULT (not a data problem; "
                              f"retried by the next run):\n{tb}", file=log, flush=True)
                        faults.append(f"{meta['lot']}/{name}: {tb.strip().splitlines()[-1]}")
                        continue
                    if st["status"] == "rejected":
                        # a rejected serial has no results.json and no certificate
                        for f in stamps.OUTPUTS:
                            (out_dir / name / f).unlink(missing_ok=True)
                    stamps.record(out_dir, name, stamp, results_json.clean(st), atomic_write)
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


def register_statuses(register, results_root, manifests, withdrawals=()):
    """Enter the accepted serials of ``manifests`` in the register: one transaction.

    The only writer of the register in a run.  Every certificate is checked
    first: its file must exist with the sha256 that is entered, else nothing
    is entered (a register never lists a certificate that does not exist).
    A statement already registered is re-verified: the software version (and
    code fingerprint) that found it unchanged is recorded.  In the same
    transaction, the current certificate of every serial now rejected is
    withdrawn: ``withdrawals`` (:func:`withdrawn_serials`) as (lot, serial, reason).

    Returns
    -------
    dict
        counts per action ("issued", "unchanged", "reverified", "withdrawn").
    """
    from .register import RegisterError

    results_root = Path(results_root)
    todo = []
    for m in manifests:
        for g in m["groups"]:
            for st in g["serials"]:
                if st["status"] != "accepted":
                    continue
                p = results_root / g["out_dir"] / st["serial"] / "certificate.pdf"
                iss = st["issue"]
                if not p.is_file() or archive.sha256_file(p) != iss["pdf_sha256"]:
                    raise SoftwareFault(f"{p} is missing or is not the file the job made; "
                                        f"{st['certificate_id']} is not registered")
                todo.append((st, iss))
    code = fingerprint.code_sha256()
    counts = {"issued": 0, "unchanged": 0, "reverified": 0, "withdrawn": 0}

    def work():
        for st, iss in todo:
            state = register.record(iss["lot"], st["serial"], st["revision"],
                                    st["certificate_id"], iss["content_sha256"],
                                    iss["pdf_sha256"], iss["issue_date"], st["supersedes"],
                                    iss["software_version"], iss.get("legacy_content_sha256"))
            if state == "pdf-differs":
                raise RegisterError(f"{st['certificate_id']} is registered with other PDF "
                                    "bytes; not entered again")
            counts[state] += 1
            counts["reverified"] += register.reverified(st["certificate_id"],
                                                        iss["verified_with"], code)
        for lot, serial, reason in withdrawals:
            counts["withdrawn"] += register.withdraw(lot, serial, reason) is not None

    register.transaction(work)
    return counts


def withdrawn_serials(manifests, plan_lots=()):
    """(lot, serial, reason) of every serial rejected in this run's batches or from lot.yaml.

    ``manifests``: the batch manifests (each group names its ``lot``); ``plan_lots``:
    the plan's lots, whose ``rejects`` are the serials refused from lot.yaml alone
    (e.g. their data folder is gone).  A whole lot refused (its lot.yaml unreadable,
    a duplicate lot id) withdraws nothing: that is the lot file's fault, not a
    finding about its serials.
    """
    def why(reasons):
        first = reasons[0] if reasons else {}
        where = first.get("file") or "lot.yaml"
        where += f" line {first['line']}" if first.get("line") else ""
        more = f" (+{len(reasons) - 1} more)" if len(reasons) > 1 else ""
        return f"serial rejected on a later run: {where}: {first.get('message', '?')}{more}"

    out = []
    for m in manifests:
        for g in m["groups"]:
            for st in g["serials"]:
                if st["status"] == "rejected" and g.get("lot"):
                    out.append((g["lot"], st["serial"], why(st.get("reasons") or [])))
    for lot in plan_lots:
        if lot.get("error") is None and (lot.get("fields") or {}).get("lot"):
            for name, reasons in lot.get("rejects", {}).items():
                out.append((lot["fields"]["lot"], name, why(reasons)))
    return out


def run_chunk(lot_dir, out_dir, serials, cfg, status_path, progress=None):
    """In-process runner of ``serials`` (names) of one lot: process, register, status JSON.

    What the workflow does for one lot in one process (tests, tools): reads
    lot.yaml, rejects what lot.yaml alone shows bad, processes the rest with
    :func:`run_batch`, enters the certificates in the register
    (:func:`register_statuses`) and writes ``{"serials": [...]}`` to
    ``status_path``.  A software fault raises :class:`SoftwareFault` (nothing
    registered, no status written).
    """
    from . import register as reg

    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    meta, error, bad, _ = archive.read_lot(lot_dir)
    if error is not None:
        atomic_write(status_path, json_bytes({"lot_error": error, "serials": []}))
        return
    entries = {}
    for s in meta["serials"]:
        entries.setdefault(s["serial"], s)
    good = [entries[n] for n in serials if n not in bad]
    group = {"lot_dir": str(lot_dir), "out_dir": str(out_dir),
             "fields": archive.lot_fields(meta), "entries": good,
             "data_serials": list(dict.fromkeys(s["serial"] for s in meta["serials"]
                                                if s["serial"] not in bad))}
    man = run_batch([group], cfg, out_dir.parent, progress=progress)
    done = {st["serial"]: st for st in man["groups"][0]["serials"]} if man["groups"] else {}
    statuses = [{"serial": n, "status": "rejected", "reasons": bad[n]} if n in bad else done[n]
                for n in serials]
    for n in serials:
        if n in bad and archive.SERIAL_RE.match(n):
            for f in ("results.json", "certificate.pdf"):
                (out_dir / n / f).unlink(missing_ok=True)
    if cfg.get("register", {}).get("enabled", True):
        with reg.open_register(cfg, out_dir) as r:
            lot_rejects = {"error": None, "fields": {"lot": meta["lot"]},
                           "rejects": {n: bad[n] for n in serials if n in bad}}
            register_statuses(r, out_dir.parent, [man], withdrawn_serials([man], [lot_rejects]))
    atomic_write(status_path, json_bytes(results_json.clean({"serials": statuses})))


def record_twins(out_dir, statuses):
    """Record, for the next run, the copies a serial's own certificate does not flag.

    The byte-identical data check of a serial compares it with the lot's serials of
    the run that processes it; a serial added later whose files are copies of an
    issued one flags the copy on its own certificate only.  For every accepted
    serial X named as a twin by others, ``results/<lot>/X/.twins.json`` lists them
    (sorted) when X's own status does not name them all, and is kept up to date once
    it exists (an empty list when the copies are gone).  It enters X's stamp and its
    batch's fingerprint (:func:`accelcal.stamps.incoming_twins`), so the next run
    processes X again and its certificate flags the copy (a new revision: the flags
    are in the statement).  Written only when its content changes.
    """
    from . import stamps

    incoming = {}
    for name, st in statuses.items():
        if st.get("status") == "accepted":
            for t in st.get("twins") or ():
                incoming.setdefault(t, set()).add(name)
    for name, st in statuses.items():
        if st.get("status") != "accepted" or not archive.SERIAL_RE.match(name):
            continue
        want = sorted(incoming.get(name, ()))
        have = stamps.incoming_twins(out_dir, name)
        missing = set(want) - set(st.get("twins") or ())
        if have is None and not missing:
            continue
        write_if_changed(Path(out_dir) / name / stamps.TWINS_NAME,
                         (json.dumps(want) + "\n").encode())


def write_if_changed(path, data: bytes):
    """atomic_write unless the file already holds exactly ``data`` (its mtime is kept)."""
    path = Path(path)
    try:
        if path.stat().st_size == len(data) and path.read_bytes() == data:
            return False
    except OSError:
        pass
    atomic_write(path, data)
    return True


def lot_summary(lot_dir, out_dir, chunk_status_paths, cfg):
    """Write rejected.json, lot-summary.csv and lot-summary.html of one lot (in-process)."""
    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    meta, error, _, warnings = archive.read_lot(lot_dir)
    if error is not None:
        return write_lot_summary(lot_dir, out_dir, None, {}, [], cfg, lot_error=error)
    statuses = {}
    for p in chunk_status_paths:
        for st in json.loads(Path(p).read_text())["serials"]:
            statuses[st["serial"]] = st
    return write_lot_summary(lot_dir, out_dir, meta, statuses, warnings, cfg)


def write_lot_summary(lot_dir, out_dir, meta, statuses, warnings, cfg, lot_error=None):
    """Write rejected.json, lot-summary.csv and lot-summary.html of one lot.

    ``meta``: lot.yaml (its ``serials`` give the rows, in order; None with
    ``lot_error``, the whole-lot reasons); ``statuses``: {serial: status}.
    Files whose bytes are unchanged are not rewritten.  Returns the paths written.
    """
    from . import report

    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    atomic_write = write_if_changed  # unchanged summaries keep their mtime
    paths = [out_dir / n for n in ("rejected.json", "lot-summary.csv", "lot-summary.html",
                                   lot_compensation.FILE_NAME)]
    if lot_error is not None:
        atomic_write(out_dir / lot_compensation.FILE_NAME, lot_compensation.csv_bytes([]))
        rej = [{"serial": "(whole lot)", "reasons": lot_error}]
        atomic_write(out_dir / "rejected.json", json_bytes(rej))
        atomic_write(out_dir / "lot-summary.csv", b"serial,status,reason\n(whole lot),rejected,"
                     + json.dumps(lot_error[0]["message"]).encode() + b"\n")
        atomic_write(out_dir / "lot-summary.html", report.summary_html(
            {"lot": lot_dir.name, "rows": [], "rejected": rej, "warnings": [],
             "lot_error": lot_error}, cfg).encode())
        return paths
    rows, rejected, seen = [], [], set()
    for s in meta["serials"]:
        name = s["serial"]
        st = statuses.get(name, {"serial": name, "status": "rejected",
                                 "reasons": [{"file": None, "line": None,
                                              "message": "not processed"}]})
        if name in seen:
            continue
        seen.add(name)
        rows.append(st)
        if st["status"] == "rejected":
            rejected.append({"serial": name, "reasons": st["reasons"]})
    atomic_write(out_dir / "rejected.json", json_bytes(rejected))
    keys = ["K1", "k0", "k2", "k3", "deltaO", "deltaP", "betaT1", "betaT2", "lambdaT1",
            "lambdaT2", "k0L", "k1"]
    units = {k: results_json.COEFF_UNITS[k] for k in keys}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    # coefficient columns carry their unit: K1_mA_per_g, k2_g_per_g2, betaT1_ppm_per_degC
    w.writerow(["serial", "status", "certificate_id", "revision", "verdict"]
               + [f"{x}_{units[x].replace('/', '_per_').replace('^', '')}" for x in keys]
               + ["flags", "reasons"])
    for st in rows:
        k = st.get("key", {})
        w.writerow([st["serial"], st["status"], st.get("certificate_id", ""),
                    st.get("revision", ""), st.get("verdict", "")]
                   + ["" if k.get(x) is None else repr(k[x]) for x in keys]
                   + [";".join(dict.fromkeys(st.get("flags", [])))]   # codes, issue 11
                   + ["; ".join(f"{r['file'] or ''}:{r['line'] or ''} {r['message']}"
                                for r in st.get("reasons", []))])
    atomic_write(out_dir / "lot-summary.csv", buf.getvalue().encode())
    atomic_write(out_dir / lot_compensation.FILE_NAME, lot_compensation.csv_bytes(rows))
    ctx = {"lot": meta["lot"], "meta": meta, "rows": rows, "rejected": rejected,
           "warnings": warnings, "keys": keys, "units": units, "lot_error": None}
    atomic_write(out_dir / "lot-summary.html", report.summary_html(ctx, cfg).encode())
    return paths


def issue_run(archive_dir, results_root, manifest_paths, cfg, receipt):
    """The run's one writer: register every certificate of the run, then the lot summaries.

    Called by the workflow's ``issue`` job after every batch job.  The plan
    (:func:`accelcal.batches.plan`) is recomputed from the archive, so the
    summaries list every serial of lot.yaml, also those rejected from lot.yaml
    alone.  Writes ``receipt`` (JSON: the register counts and every summary
    file with its sha256, checked when the next run builds its DAG).
    """
    from . import batches
    from . import register as reg

    results_root = Path(results_root)
    manifests = [json.loads(Path(p).read_text()) for p in manifest_paths]
    kind, target = reg.parse_location(reg.register_location(cfg, results_root))
    p = batches.plan(archive_dir, results_root, cfg, target if kind == "sqlite" else None,
                     cache=True)
    counts = None
    if cfg.get("register", {}).get("enabled", True):
        with reg.open_register(cfg, results_root / "_") as r:
            counts = register_statuses(r, results_root, manifests,
                                       withdrawn_serials(manifests, p["lots"]))
    by_out = {}
    for m in manifests:
        for g in m["groups"]:
            d = by_out.setdefault(g["out_dir"], {})
            for st in g["serials"]:
                d[st["serial"]] = st
    files = {}
    for lot in p["lots"]:
        out = Path(lot["out"])
        if out.exists() and not out.is_dir():  # e.g. a lot folder named like the register
            print(f"lot folder {lot['folder']}/ not processed: {lot['error'][0]['message']}",
                  file=sys.stderr)
            continue
        if lot["error"] is not None:
            paths = write_lot_summary(lot["dir"], out, None, {}, [], cfg, lot_error=lot["error"])
        else:
            statuses = dict(by_out.get(out.relative_to(results_root).as_posix(), {}))
            for name, reasons in lot["rejects"].items():
                statuses[name] = {"serial": name, "status": "rejected", "reasons": reasons}
                if archive.SERIAL_RE.match(name):
                    for f in ("results.json", "certificate.pdf"):
                        (out / name / f).unlink(missing_ok=True)
            meta = {**lot["fields"], "serials": [{"serial": n} for n in lot["names"]]}
            paths = write_lot_summary(lot["dir"], out, meta, statuses, lot["warnings"], cfg)
            record_twins(out, statuses)
        for q in paths:
            files[Path(q).relative_to(results_root).as_posix()] = batches.file_record(q)
    atomic_write(receipt, json_bytes({"register": counts, "files": files}))
    return counts
