"""Batch driver: a chunk of serials per process, then the lot summary.

Snakemake calls :func:`run_chunk` once per chunk of serials (so a 500-serial
lot starts ~20 interpreters, not thousands) and :func:`lot_summary` once per
lot.  Each serial is independent: an error in one is recorded in its status
and never stops the others.  Outputs are written atomically; the archive is
only ever read.
"""
from __future__ import annotations

import contextlib
import csv
import gc
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from . import archive
from .certificate import SigningError
from .ingest import InputError

ROOT = Path(__file__).resolve().parents[2]


def software_version():
    """git describe of the checkout, else the package version file."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty",
                              "--tags"], capture_output=True, text=True, timeout=10)
        if out.returncode == 0 and out.stdout.strip():
            return "accelcal " + out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return "accelcal " + (ROOT / "VERSION").read_text().strip()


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


def json_bytes(obj):
    return (json.dumps(obj, indent=1, sort_keys=False, allow_nan=False) + "\n").encode()


def _clean(o):
    """numpy scalars -> Python, NaN -> None, recursively (JSON has no NaN)."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    return o


def finish_results(out, meta, cfg, serial_entry, version, cfg_sha):
    """Add uncertainty, conformity, certificate id and provenance to the results."""
    from . import conformity, uncertainty

    res = out["results"]
    ub = uncertainty.evaluate(out, meta, cfg)
    for k, u in ub["coefficients"].items():
        e = res["coefficients"].get(k)
        if e is not None and e.get("value") is not None:
            e["U"], e["k"] = u["U"], u["k"]
            e.update({x: u[x] for x in ("coverage_interval", "U_basis") if x in u})
    out["budget"] = ub
    res["uncertainty_budget"] = budget_record(ub, res["coefficients"])
    res["conformity"] = conformity.judge(res["coefficients"], out, cfg)
    res["conformity_statement"] = conformity.statement(res, cfg)
    res["provenance"] = {
        "inputs": [{"file": "lot.yaml", "sha256": meta["_sha256"]}]
        + [{"file": f, "sha256": h} for f, h in sorted(out["inputs"].hashes.items())],
        "software_version": version,
        "config_sha256": cfg_sha,
    }
    return _clean(res)


def budget_record(ub, coeffs):
    """The uncertainty budget of every coefficient for results.json (audits).

    ``u`` values are standard uncertainties in the coefficient's unit; the
    certificate prints the main coefficients' budget, this holds all of them,
    with the first-order (JCGM 100) cross-check where evaluated.
    """
    keep = ("source", "key", "u", "u_gum", "distribution", "model")
    per = {}
    for key, rows in ub["budget"].items():
        e = coeffs.get(key, {})
        per[key] = {"unit": e.get("unit"), "u": ub["u"].get(key),
                    "u_first_order": ub["u_gum"].get(key),
                    "sources": [{("u_first_order" if k == "u_gum" else k): b[k]
                                 for k in keep if k in b} for b in rows]}
    return {"method": "Monte Carlo propagation through the whole solve (JCGM 101:2008); "
                      "random components: chi-square / Student-t intervals",
            "draws": ub["draws"], "seed": str(ub["seed"]),  # > 2**63: a string for JSON readers
            "coverage_probability": ub["coverage_probability"], "coefficients": per}


def certificate_id(lot, serial, revision):
    """Deterministic certificate id (see :func:`accelcal.register.certificate_id`)."""
    from .register import certificate_id as _cid

    return _cid(lot, serial, revision)


# configuration keys that only locate files or size jobs: they do not enter the config
# hash, so a rerun into another results folder (or with other job sizes) gives
# byte-identical results.json and certificate.pdf
CONFIG_LOCATION_KEYS = ("archive", "results", "batch", "trends")   # trends: across lots only


def config_sha256(cfg):
    """sha256 of the canonical JSON of the configuration without its location keys."""
    body = {k: v for k, v in cfg.items() if k not in CONFIG_LOCATION_KEYS}
    if isinstance(body.get("register"), dict):
        body["register"] = {k: v for k, v in body["register"].items() if k != "path"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def process_one(lot_dir, out_dir, meta, serial_entry, cfg, version, cfg_sha, register=None):
    """Process one serial; returns its status dict for the chunk manifest."""
    from . import certificate, pipeline, report
    from .register import content_sha256

    serial = serial_entry["serial"]
    out = pipeline.process_serial(lot_dir, meta, serial_entry, cfg)
    blocked = archive.equipment_overdue(meta)
    if blocked:
        raise InputError(blocked)
    res = finish_results(out, meta, cfg, serial_entry, version, cfg_sha)
    # templates and fonts shape the certificate: a change of them is a new revision
    res["provenance"]["templates_sha256"] = certificate.templates_sha256()
    # signed or unsigned draft (and by whom): part of the content, known before signing
    res["signature"] = certificate.signature_record(cfg)
    # content hash without the id: decides whether a new revision is due
    content_sha = content_sha256(res)
    rev, supersedes = (1, None) if register is None else register.revision_for(
        meta["lot"], serial, content_sha)
    cid = certificate_id(meta["lot"], serial, rev)
    res = {**{k: res[k] for k in ("format_version", "lot", "serial", "product")},
           "certificate_id": cid, "revision": rev, "supersedes": supersedes,
           **{k: v for k, v in res.items() if k not in ("format_version", "lot", "serial",
                                                          "product")}}
    rbytes = json_bytes(res)
    pdf = report.certificate_pdf(res, out, meta, cfg, rbytes, content_sha)
    if register is not None:  # entered before the files are written: no unregistered PDF
        state = register.record(meta["lot"], serial, rev, cid, content_sha,
                                hashlib.sha256(pdf).hexdigest(), report.issue_date(meta, cfg),
                                supersedes, version)
        if state == "pdf-differs" and res["signature"]["status"] == "signed":
            # a signed file differs on every signing (its time): an unchanged rerun keeps
            # the issued, registered file when it is still there
            kept = Path(out_dir) / serial / "certificate.pdf"
            reg_sha = register.get(cid)["pdf_sha256"]
            if kept.is_file() and hashlib.sha256(kept.read_bytes()).hexdigest() == reg_sha:
                pdf, state = kept.read_bytes(), "unchanged"
        if state == "pdf-differs":
            print(f"warning: {cid}: same content but other PDF bytes than the registered "
                  "certificate (was the renderer changed?)", file=sys.stderr, flush=True)
    sdir = Path(out_dir) / serial
    atomic_write(sdir / "results.json", rbytes)
    atomic_write(sdir / "certificate.pdf", pdf)
    c = res["coefficients"]
    verdicts = [v["verdict"] for v in res.get("conformity", [])]
    overall = "fail" if "fail" in verdicts else "inconclusive" if "inconclusive" in verdicts \
        else "pass"
    return {"serial": serial, "status": "accepted", "certificate_id": cid, "revision": rev,
            "supersedes": supersedes, "verdict": overall,
            "key": {k: c[k]["value"] for k in ("K1", "k0", "k2", "k3", "deltaO", "deltaP",
                                              "betaT1", "betaT2", "lambdaT1", "lambdaT2",
                                              "k0L", "k1") if k in c},
            "notes": out.get("notes", [])}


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


def run_chunk(lot_dir, out_dir, serials, cfg, status_path, progress=None):
    """Process ``serials`` (names) of one lot and write the chunk status JSON.

    A serial whose stamp (:mod:`accelcal.stamps`: inputs, lot.yaml entry and
    lot fields, config, code) matches the one recorded with its outputs is not
    processed again: its recorded status is reused.  ``progress``, when given,
    is called as ``progress(i, n, name, status, skipped)`` after each serial.
    """
    from . import fastrender, stamps
    from . import register as reg

    t_start, c_start = time.perf_counter(), time.process_time()
    fastrender.install()
    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    version = software_version()
    cfg_sha = config_sha256(cfg)
    statuses = []
    try:
        meta = archive.load_lot(lot_dir)
    except archive.LotError as e:
        atomic_write(status_path, json_bytes({"lot_error": e.reasons, "serials": []}))
        return
    bad, _ = archive.serial_checks(meta, lot_dir)
    entries = {}
    for s in meta["serials"]:
        entries.setdefault(s["serial"], s)
    register = reg.open_register(cfg, out_dir) if cfg.get("register", {}).get("enabled", True) \
        else None
    n = len(serials)
    n_skipped, cfg_fp = 0, stamps.config_fingerprint(cfg)
    reuse = cfg.get("batch", {}).get("reuse_unchanged", True)
    for i, name in enumerate(serials, 1):
        st, stamp, skipped = None, None, False
        if name in bad:
            st = {"serial": name, "status": "rejected", "reasons": bad[name]}
        else:
            stamp = stamps.serial_stamp(lot_dir, meta, entries[name], cfg_fp, version)
            st = stamps.load_current(out_dir, name, stamp) if reuse else None
            skipped = st is not None
            n_skipped += skipped
            if not skipped:
                stamps.clear(out_dir, name)
        if st is None:
            try:
                with _gc_paused():
                    st = process_one(lot_dir, out_dir, meta, entries[name], cfg, version,
                                     cfg_sha, register)
            except InputError as e:
                st = {"serial": name, "status": "rejected", "reasons": e.reasons}
            except SigningError:   # key or passphrase unusable: the job fails, loudly
                raise
            except Exception as e:  # never let one serial stop the lot
                tb = traceback.format_exc(limit=3).strip().splitlines()[-1]
                st = {"serial": name, "status": "rejected",
                      "reasons": [{"file": None, "line": None,
                                   "message": f"internal error while processing: {e!r} ({tb})"}]}
                stamp = None  # a software fault is retried on the next run
        if st["status"] == "rejected" and not skipped:
            # a rejected serial has no results.json and no certificate
            for f in ("results.json", "certificate.pdf"):
                p = out_dir / name / f if archive.SERIAL_RE.match(name) else None
                if p is not None and p.exists():
                    p.unlink()
        if stamp is not None and not skipped:
            stamps.record(out_dir, name, stamp, _clean(st), atomic_write)
        statuses.append(st)
        print(f"[{meta['lot']}] {i}/{n} {name}: {st['status']}"
              + (" (unchanged, not reprocessed)" if skipped else ""), file=sys.stderr, flush=True)
        if progress is not None:
            progress(i, n, name, st["status"], skipped)
    if register is not None:
        register.close()
    atomic_write(status_path, json_bytes(_clean({"serials": statuses})))
    n_rej = sum(st["status"] == "rejected" for st in statuses)
    print(f"[{meta['lot']}] chunk done: {n} serials ({n - n_skipped} processed, {n_skipped} "
          f"unchanged, {n_rej} rejected) in {time.perf_counter() - t_start:.1f} s "
          f"({time.process_time() - c_start:.1f} s CPU)",
          file=sys.stderr, flush=True)


def lot_summary(lot_dir, out_dir, chunk_status_paths, cfg):
    """Write rejected.json, lot-summary.csv and lot-summary.html of one lot."""
    from . import report

    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    try:
        meta = archive.load_lot(lot_dir)
    except archive.LotError as e:
        rej = [{"serial": "(whole lot)", "reasons": e.reasons}]
        atomic_write(out_dir / "rejected.json", json_bytes(rej))
        atomic_write(out_dir / "lot-summary.csv", b"serial,status,reason\n(whole lot),rejected,"
                     + json.dumps(e.reasons[0]["message"]).encode() + b"\n")
        atomic_write(out_dir / "lot-summary.html", report.summary_html(
            {"lot": lot_dir.name, "rows": [], "rejected": rej, "warnings": [],
             "lot_error": e.reasons}, cfg).encode())
        return
    statuses = {}
    for p in chunk_status_paths:
        for st in json.loads(Path(p).read_text())["serials"]:
            statuses[st["serial"]] = st
    _, warnings = archive.serial_checks(meta, lot_dir)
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
    from .pipeline import COEFF_UNITS

    units = {k: COEFF_UNITS[k] for k in keys}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    # coefficient columns carry their unit: K1_mA_per_g, k2_g_per_g2, betaT1_ppm_per_degC
    w.writerow(["serial", "status", "certificate_id", "revision", "verdict"]
               + [f"{x}_{units[x].replace('/', '_per_').replace('^', '')}" for x in keys]
               + ["reasons"])
    for st in rows:
        k = st.get("key", {})
        w.writerow([st["serial"], st["status"], st.get("certificate_id", ""),
                    st.get("revision", ""), st.get("verdict", "")]
                   + ["" if k.get(x) is None else repr(k[x]) for x in keys]
                   + ["; ".join(f"{r['file'] or ''}:{r['line'] or ''} {r['message']}"
                                for r in st.get("reasons", []))])
    atomic_write(out_dir / "lot-summary.csv", buf.getvalue().encode())
    ctx = {"lot": meta["lot"], "meta": meta, "rows": rows, "rejected": rejected,
           "warnings": warnings, "keys": keys, "units": units, "lot_error": None}
    atomic_write(out_dir / "lot-summary.html", report.summary_html(ctx, cfg).encode())
