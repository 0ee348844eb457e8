"""The run's issue job: the one writer of the register, then every lot's summary.

:func:`issue_run` registers the serials of every batch manifest (revisions,
withdrawals, twins), then writes each lot's rejected.json and lot-summary.csv/html.
:func:`run_chunk` and :func:`lot_summary` do a batch and the issue for one lot in one
process (tests, tools).
"""
from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path

from ..archive import layout, lot_reader, safe_fs
from ..science import results_json
from . import fingerprint
from .batch_job import run_batch
from .job_files import SoftwareFault, atomic_write, json_bytes, write_if_changed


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
    from ..issuance.register import RegisterError

    results_root = Path(results_root)
    todo = []
    for m in manifests:
        for g in m["groups"]:
            for st in g["serials"]:
                if st["status"] != "accepted":
                    continue
                p = results_root / g["out_dir"] / st["serial"] / "certificate.pdf"
                iss = st["issue"]
                if not p.is_file() or safe_fs.sha256_file(p) != iss["pdf_sha256"]:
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
    from ..issuance import register as reg

    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    meta, error, bad, _ = lot_reader.read_lot(lot_dir)
    if error is not None:
        atomic_write(status_path, json_bytes({"lot_error": error, "serials": []}))
        return
    entries = {}
    for s in meta["serials"]:
        entries.setdefault(s["serial"], s)
    good = [entries[n] for n in serials if n not in bad]
    group = {"lot_dir": str(lot_dir), "out_dir": str(out_dir),
             "fields": lot_reader.lot_fields(meta), "entries": good,
             "data_serials": list(dict.fromkeys(s["serial"] for s in meta["serials"]
                                                if s["serial"] not in bad))}
    man = run_batch([group], cfg, out_dir.parent, progress=progress)
    done = {st["serial"]: st for st in man["groups"][0]["serials"]} if man["groups"] else {}
    statuses = [{"serial": n, "status": "rejected", "reasons": bad[n]} if n in bad else done[n]
                for n in serials]
    for n in serials:
        if n in bad and layout.SERIAL_RE.match(n):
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
    batch's fingerprint (:func:`accelcal.run.stamps.incoming_twins`), so the next run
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
        if st.get("status") != "accepted" or not layout.SERIAL_RE.match(name):
            continue
        want = sorted(incoming.get(name, ()))
        have = stamps.incoming_twins(out_dir, name)
        missing = set(want) - set(st.get("twins") or ())
        if have is None and not missing:
            continue
        write_if_changed(Path(out_dir) / name / stamps.TWINS_NAME,
                         (json.dumps(want) + "\n").encode())


def lot_summary(lot_dir, out_dir, chunk_status_paths, cfg):
    """Write rejected.json, lot-summary.csv and lot-summary.html of one lot (in-process)."""
    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    meta, error, _, warnings = lot_reader.read_lot(lot_dir)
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
    from ..issuance import summary_page

    lot_dir, out_dir = Path(lot_dir), Path(out_dir)
    atomic_write = write_if_changed  # unchanged summaries keep their mtime
    paths = [out_dir / n for n in ("rejected.json", "lot-summary.csv", "lot-summary.html")]
    if lot_error is not None:
        rej = [{"serial": "(whole lot)", "reasons": lot_error}]
        atomic_write(out_dir / "rejected.json", json_bytes(rej))
        atomic_write(out_dir / "lot-summary.csv", b"serial,status,reason\n(whole lot),rejected,"
                     + json.dumps(lot_error[0]["message"]).encode() + b"\n")
        atomic_write(out_dir / "lot-summary.html", summary_page.summary_html(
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
    ctx = {"lot": meta["lot"], "meta": meta, "rows": rows, "rejected": rejected,
           "warnings": warnings, "keys": keys, "units": units, "lot_error": None}
    atomic_write(out_dir / "lot-summary.html", summary_page.summary_html(ctx, cfg).encode())
    return paths


def issue_run(archive_dir, results_root, manifest_paths, cfg, receipt):
    """The run's one writer: register every certificate of the run, then the lot summaries.

    Called by the workflow's ``issue`` job after every batch job.  The plan
    (:func:`accelcal.run.batches.plan`) is recomputed from the archive, so the
    summaries list every serial of lot.yaml, also those rejected from lot.yaml
    alone.  Writes ``receipt`` (JSON: the register counts and every summary
    file with its sha256, checked when the next run builds its DAG).
    """
    from ..issuance import register as reg
    from . import batches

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
                if layout.SERIAL_RE.match(name):
                    for f in ("results.json", "certificate.pdf"):
                        (out / name / f).unlink(missing_ok=True)
            meta = {**lot["fields"], "serials": [{"serial": n} for n in lot["names"]]}
            paths = write_lot_summary(lot["dir"], out, meta, statuses, lot["warnings"], cfg)
            record_twins(out, statuses)
        for q in paths:
            files[Path(q).relative_to(results_root).as_posix()] = batches.file_record(q)
    atomic_write(receipt, json_bytes({"register": counts, "files": files}))
    return counts
