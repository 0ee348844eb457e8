"""Register of issued certificates (SQLite by default; portable SQL for PostgreSQL later).

One row per issued certificate::

    certificate_id  lot  serial  revision  content_sha256  pdf_sha256  issue_date
    supersedes  superseded_by  software_version  recorded_utc  withdrawn_utc
    withdrawn_reason

Rules (ISO/IEC 17025 §7.8.8):

* Ids are deterministic, ``CAL/<lot>/<serial>/R<revision>``. Lot and serial
  names can never contain "/" (archive format), so the id is unique and can
  be parsed back.
* The *content hash* (column ``content_sha256``) is the hash of what the
  certificate **states** (:func:`content_sha256`): the canonical JSON of
  results.json without the fields that name the certificate itself
  (certificate_id, revision, supersedes) and without the fields that only say
  which software made it (``provenance.software_version``,
  ``provenance.templates_sha256``).  Rerunning unchanged data -- with the same
  or with a new software version -- gives the same hash and therefore the same
  id: nothing new is issued; a new software version is recorded in the table
  ``verifications`` (the certificate was re-verified with it).
* A changed statement (values, uncertainties, verdicts, flags, inputs, the
  configuration that defines the method) gives a new revision with a new id;
  the new row names the id it supersedes and the old row is kept, marked
  ``superseded_by``.
* A certificate whose serial is rejected on a later run (its data corrected the
  wrong way, its folder gone: the run deletes its results.json and PDF) is
  **withdrawn**: its row is kept, with ``withdrawn_utc`` and
  ``withdrawn_reason`` (:meth:`Register.withdraw`); :meth:`Register.verify_pdf`
  fails a copy of it.  When the serial is accepted again, the next revision is
  issued and supersedes the withdrawn one (a withdrawn certificate never comes
  back under its own id).
* One writer per run: chunk jobs only read the register (to pick revisions);
  the pipeline's ``issue`` job enters every certificate of the run in one
  transaction, after checking that each file exists with the hash it enters
  (docs/certificates.md, "One writer").

* A certificate issued with a Digital Calibration Certificate records the DCC's
  sha256 (``dcc_sha256``; '' without one): :meth:`Register.verify_pdf` then checks
  the ``certificate.dcc.xml`` embedded in the PDF and the one beside it.

The register is addressed by a path or URL (``sqlite:///abs/path``,
``sqlite:relative/path``, ``postgresql://user@host/db``, a Unix socket as
``postgresql://user@/db?host=/run/postgresql``).  Schema, migrations, locks and
retries: :mod:`accelcal.issuance.register_db` (the same queries on both engines).  Ids
and content hashes: :mod:`accelcal.issuance.register_ids`; locations:
:mod:`accelcal.issuance.register_engines`; the checks that read a PDF:
:mod:`accelcal.issuance.register_verify` (their names re-exported here).
"""
from __future__ import annotations

import csv
import hashlib
from pathlib import Path

from .register_db import (  # noqa: F401
    COLUMNS,
    SCHEMA_VERSION,
    VERIFICATION_COLUMNS,
    Connection,
    RegisterError,
    check_no_password,
    clean_row,
    parse_location,
    redact,
)
from .register_db import utc_now as _utc_now
from .register_engines import register_location  # noqa: F401
from .register_ids import (  # noqa: F401
    ID_KEYS,
    SOFTWARE_KEYS,
    certificate_id,
    content_sha256,
    legacy_content_sha256,
    statement,
)
from .register_verify import (  # noqa: F401
    DCC_NAME,
    _content_checks,
    _dcc_checks,
    _embedded,
    _signature_check,
)


class RegisterConflict(RegisterError):
    """Another run entered the serial first: the revision this run chose is stale.

    ``keys``: the (lot, serial) of this run's certificates that no longer fit the
    register (:meth:`Register.stale`), filled in by the caller that knows them all.
    """

    def __init__(self, message, keys=()):
        super().__init__(message)
        self.keys = list(keys)


class Register:
    """The register of issued certificates.

    Parameters
    ----------
    location : str or path
        SQLite file path, ``sqlite:`` URL, or ``postgresql://`` URL (no password in
        it: PGPASSWORD or ~/.pgpass).
    readonly : bool
        Read only (chunk jobs pick revisions): no migration, no write.
    """

    def __init__(self, location, readonly=False):
        self.conn = Connection(location, readonly=readonly)
        self.dialect = self.conn.dialect
        self.location = self.conn.target
        self.readonly = readonly
        self.exists = True
        if readonly:
            self.exists = self.conn.dialect.has_table(self.conn.x, "certificates")
            if not self.exists:   # nothing issued yet: every serial starts at revision 1
                return
            if self.conn.version() > SCHEMA_VERSION:
                raise RegisterError(f"register {self.conn.where} has schema version "
                                    f"{self.conn.version()}, newer than this software's "
                                    f"{SCHEMA_VERSION}")
            self.conn.load_columns()
        else:
            self.conn.migrate()
        self._select = self.conn.select_list()

    # -- plumbing ---------------------------------------------------------------------------
    def _x(self, sql, params=()):
        return self.conn.x(sql, params)

    def _tx(self, fn):
        return self.conn.tx(fn)

    def _row(self, r):
        return clean_row(COLUMNS, r)

    def _lock(self, lot, serial):
        """The serial's lock, for the rest of the transaction (PostgreSQL)."""
        self.conn.lock_serial(lot, serial)

    # -- queries ----------------------------------------------------------------------------
    def get(self, cid):
        """The entry of one certificate.

        Parameters
        ----------
        cid : str
            Certificate id (:func:`certificate_id`).

        Returns
        -------
        dict or None
            Its row ``{column: value}``, None when it is not registered.
        """
        return self._row(self._x(f"SELECT {self._select} FROM certificates "
                                 "WHERE certificate_id = ?", (cid,)).fetchone())

    def by_pdf(self, pdf_sha):
        """Entries whose recorded PDF has a given sha256.

        Parameters
        ----------
        pdf_sha : str
            sha256 (hex) of a PDF file.

        Returns
        -------
        list of dict
            Their rows, by certificate id (empty when none).
        """
        return [self._row(r) for r in self._x(
            f"SELECT {self._select} FROM certificates WHERE pdf_sha256 = ? ORDER BY "
            + self.dialect.order("certificate_id"), (pdf_sha,)).fetchall()]

    def current(self, lot, serial):
        """The latest (not superseded) entry of a serial.

        Parameters
        ----------
        lot, serial : str
            Lot and serial names.

        Returns
        -------
        dict or None
            Its row (withdrawn or not), None when the serial was never issued.
        """
        return self._row(self._x(
            f"SELECT {self._select} FROM certificates WHERE lot = ? AND serial = ? "
            "ORDER BY revision DESC LIMIT 1", (lot, serial)).fetchone())

    def entries(self, lot=None, serial=None, current_only=False):
        """All entries (optionally of one lot / serial), ordered by lot, serial, revision.

        Parameters
        ----------
        lot, serial : str, optional
            Only this lot's / this serial's entries (None: all).
        current_only : bool
            Only the entries not superseded.

        Returns
        -------
        list of dict
            The rows.
        """
        where, params = [], []
        if lot is not None:
            where.append("lot = ?")
            params.append(lot)
        if serial is not None:
            where.append("serial = ?")
            params.append(serial)
        if current_only:
            where.append("superseded_by IS NULL")
        sql = f"SELECT {self._select} FROM certificates"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY " + self.dialect.order("lot", "serial", "revision")
        return [self._row(r) for r in self._x(sql, tuple(params)).fetchall()]

    # -- issuing ----------------------------------------------------------------------------
    def record(self, lot, serial, rev, cid, content_sha, pdf_sha, issue_date, supersedes,
               software_version=None, legacy_sha=None, dcc_sha=""):
        """Enter an issued certificate (idempotent for an unchanged rerun).

        Parameters
        ----------
        dcc_sha : str
            sha256 (hex) of the certificate's DCC (``certificate.dcc.xml``), '' when
            it has none; kept with a new entry (an existing one keeps its own).

        Returns
        -------
        str
            "issued" (new entry), "unchanged" (same id, same content and PDF),
            or "pdf-differs" (same id and content, but other PDF bytes than
            recorded: the recorded hash is kept, verification of the new file
            will fail).

        Raises
        ------
        RegisterError
            The id exists with other content, or ``supersedes`` is no longer
            the current entry of the serial (a concurrent issue).
        """
        if cid != certificate_id(lot, serial, rev):
            raise RegisterError(f"certificate id {cid} does not match {lot}/{serial}/R{rev}")

        def work():
            self._lock(lot, serial)
            row = self.get(cid)
            if row is not None:
                if legacy_sha is not None and row["content_sha256"] == legacy_sha:
                    # entered by a version that hashed the whole provenance: same statement
                    self._x("UPDATE certificates SET content_sha256 = ? WHERE certificate_id "
                            "= ?", (content_sha, cid))
                    row["content_sha256"] = content_sha
                if row["content_sha256"] != content_sha:
                    raise RegisterConflict(f"{cid} is already registered with other content; "
                                           "rerun to issue a new revision", [(lot, serial)])
                return "unchanged" if row["pdf_sha256"] == pdf_sha else "pdf-differs"
            cur = self.current(lot, serial)
            if (cur["certificate_id"] if cur else None) != supersedes:
                raise RegisterConflict(f"{cid}: expected to supersede {supersedes}, but the "
                                       f"current entry is {cur and cur['certificate_id']}",
                                       [(lot, serial)])
            self._x(f"INSERT INTO certificates ({', '.join(COLUMNS)}) VALUES "
                    f"({', '.join('?' * len(COLUMNS))})",
                    (cid, lot, serial, int(rev), content_sha, pdf_sha, issue_date, supersedes,
                     None, software_version, _utc_now(), None, None, dcc_sha or ""))
            if supersedes:
                self._x("UPDATE certificates SET superseded_by = ? WHERE certificate_id = ?",
                        (cid, supersedes))
            return "issued"

        return self._tx(work)

    def withdraw(self, lot, serial, reason):
        """Withdraw the serial's current certificate (its serial is now rejected).

        The row is kept (its PDF hash still identifies a copy), with the time
        (UTC) and the reason.

        Parameters
        ----------
        lot, serial : str
            Lot and serial names.
        reason : str
            Why (kept to its first 2,000 characters).

        Returns
        -------
        str or None
            The certificate id withdrawn; None when the serial has no entry or its
            current one is already withdrawn.
        """
        def work():
            self._lock(lot, serial)
            cur = self.current(lot, serial)
            if cur is None or cur["withdrawn_utc"]:
                return None
            self._x("UPDATE certificates SET withdrawn_utc = ?, withdrawn_reason = ? WHERE "
                    "certificate_id = ?", (_utc_now(), str(reason)[:2000],
                                           cur["certificate_id"]))
            return cur["certificate_id"]

        return self._tx(work)

    def reverified(self, cid, software_version, code_sha256=""):
        """Record that ``cid`` was re-verified (same statement) with this software.

        Parameters
        ----------
        cid : str
            Certificate id.
        software_version : str
            The software that re-verified it.
        code_sha256 : str
            sha256 (hex) of its product code ('' when not known).

        Returns
        -------
        bool
            True when this (version, code) was not yet recorded for ``cid``.
        """
        def work():
            cur = self._x("INSERT INTO verifications (certificate_id, software_version, "
                          "code_sha256, recorded_utc) VALUES (?, ?, ?, ?) ON CONFLICT "
                          "(certificate_id, software_version, code_sha256) DO NOTHING",
                          (cid, software_version, code_sha256, _utc_now()))
            return cur.rowcount == 1

        return self._tx(work)

    def verifications(self, cid=None):
        """Re-verifications recorded (all, or of one certificate), oldest first.

        Parameters
        ----------
        cid : str, optional
            Only this certificate's (None: all).

        Returns
        -------
        list of dict
            ``certificate_id``, ``software_version``, ``code_sha256``,
            ``recorded_utc`` (ISO 8601 UTC) of each.
        """
        sql = (f"SELECT {', '.join(VERIFICATION_COLUMNS)} FROM verifications"
               + (" WHERE certificate_id = ?" if cid else "") + " ORDER BY "
               + self.dialect.order("recorded_utc", "certificate_id", "software_version"))
        return [clean_row(VERIFICATION_COLUMNS, r)
                for r in self._x(sql, (cid,) if cid else ()).fetchall()]

    def transaction(self, fn):
        """Run ``fn()`` in one write transaction (all or nothing).

        On PostgreSQL ``fn`` may run more than once (a serialization failure or a
        deadlock retries the whole transaction): it must start from its own state.

        Parameters
        ----------
        fn : callable
            The work, called without arguments.

        Returns
        -------
        object
            What ``fn`` returns.

        Raises
        ------
        RegisterError
            A driver error (rolled back) or too many retries.
        """
        return self._tx(fn)

    def stale(self, items):
        """The certificates of a run that no longer fit the register (another run was first).

        Parameters
        ----------
        items : iterable of tuple
            (lot, serial, certificate_id, content_sha256, supersedes, legacy sha or None)
            of each certificate a run is about to enter.

        Returns
        -------
        list of tuple
            (lot, serial) of those whose id is registered with other content, or whose
            new id would not supersede the serial's current entry.
        """
        out = []
        for lot, serial, cid, csha, sup, legacy in items:
            row = self.get(cid)
            if row is not None:
                if row["content_sha256"] not in (csha, legacy):
                    out.append((lot, serial))
                continue
            cur = self.current(lot, serial)
            if (cur["certificate_id"] if cur else None) != sup:
                out.append((lot, serial))
        return out

    def is_empty(self):
        """Whether the register holds no certificate and no re-verification.

        Returns
        -------
        bool
        """
        return (self._x("SELECT COUNT(*) FROM certificates").fetchone()[0] == 0
                and self._x("SELECT COUNT(*) FROM verifications").fetchone()[0] == 0)

    # -- verification -----------------------------------------------------------------------
    def verify_pdf(self, pdf, dcc_path=None):
        """Check a certificate PDF against the register.

        Checks: the PDF's sha256 is the one recorded for its id; the embedded
        results.json (if any) has the recorded content hash and names the same
        id and revision; the signature; when the entry records a DCC hash, the
        ``certificate.dcc.xml`` embedded in the PDF and the one beside the PDF
        (or ``dcc_path``) both have it; the certificate is neither superseded
        nor withdrawn.

        Parameters
        ----------
        pdf : path or bytes
            The certificate PDF.
        dcc_path : path, optional
            The DCC file to check; default ``certificate.dcc.xml`` beside ``pdf``.

        Returns
        -------
        dict
            ``ok`` (bool), ``certificate_id``, ``pdf_sha256``, ``checks`` (list of
            ``{"check", "ok", "detail"}``), ``entry`` (register row or None).
        """
        data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
        if dcc_path is None and not isinstance(pdf, (bytes, bytearray)):
            dcc_path = Path(pdf).with_name(DCC_NAME)
        pdf_sha = hashlib.sha256(data).hexdigest()
        checks = []

        def check(name, ok, detail):
            checks.append({"check": name, "ok": bool(ok), "detail": detail})

        res, att = _embedded(data, check)
        cid = res.get("certificate_id") if isinstance(res, dict) else None
        entry = self.get(cid) if cid else None
        if entry is None:
            hits = self.by_pdf(pdf_sha)
            entry = hits[0] if hits else None
            cid = entry["certificate_id"] if entry else cid
        if entry is None:
            check("registered", False, f"no entry for {cid or 'this file'} in the register")
            return {"ok": False, "certificate_id": cid, "pdf_sha256": pdf_sha,
                    "checks": checks, "entry": None}
        check("registered", True, f"{entry['certificate_id']} issued {entry['issue_date']}")
        check("PDF hash", pdf_sha == entry["pdf_sha256"],
              "sha256 of the file matches the register" if pdf_sha == entry["pdf_sha256"]
              else f"sha256 {pdf_sha} differs from the registered {entry['pdf_sha256']}")
        _content_checks(check, res, entry)
        check(*_signature_check(data, res))
        if entry.get("dcc_sha256"):
            _dcc_checks(check, entry["dcc_sha256"], att, dcc_path)
        sup, wd = entry["superseded_by"], entry.get("withdrawn_utc")
        check("current", sup is None and not wd,
              f"superseded by {sup}; this certificate is withdrawn" if sup
              else f"withdrawn {wd}: {entry.get('withdrawn_reason') or 'no reason recorded'}"
              if wd else "not superseded, not withdrawn")
        return {"ok": all(c["ok"] for c in checks), "certificate_id": entry["certificate_id"],
                "pdf_sha256": pdf_sha, "checks": checks, "entry": entry}

    # -- copy and audit ---------------------------------------------------------------------
    def copy_from(self, source):
        """Copy every row of register ``source`` here, values as they are (one transaction).

        Parameters
        ----------
        source : Register
            The register to copy (read only is enough).

        Returns
        -------
        tuple of int
            (certificates, re-verifications) copied, checked row by row against the
            source after the copy.

        Raises
        ------
        RegisterError
            This register is not empty, or the copy differs from the source.
        """
        certs, vers = source.entries(), source.verifications()

        def work():
            if not self.is_empty():
                raise RegisterError(f"register {self.conn.where} is not empty: a "
                                    "migration only fills an empty register")
            for e in certs:
                self._x(f"INSERT INTO certificates ({', '.join(COLUMNS)}) VALUES "
                        f"({', '.join('?' * len(COLUMNS))})", tuple(e[c] for c in COLUMNS))
            for v in vers:
                self._x(f"INSERT INTO verifications ({', '.join(VERIFICATION_COLUMNS)}) "
                        "VALUES (?, ?, ?, ?)", tuple(v[c] for c in VERIFICATION_COLUMNS))

        self._tx(work)
        if self.entries() != certs or sorted(map(str, self.verifications())) != \
                sorted(map(str, vers)):
            raise RegisterError(f"register {self.conn.where}: the copy differs from the "
                                "source after the migration")
        return len(certs), len(vers)

    def export_csv(self, out):
        """Write the whole register as CSV (an audit).

        Parameters
        ----------
        out : text stream
            Where to write (opened with ``newline=""``).

        Returns
        -------
        int
            Lines written, header excluded.

        Notes
        -----
        One header, then one line per certificate (``record`` = "certificate",
        every column) and one per re-verification (``record`` = "verification":
        certificate_id, software_version, code_sha256, recorded_utc), in the
        register's order.
        """
        head = ["record", *COLUMNS, "code_sha256"]
        w = csv.writer(out, lineterminator="\n")
        w.writerow(head)
        n = 0
        for e in self.entries():
            w.writerow(["certificate", *("" if e[c] is None else e[c] for c in COLUMNS), ""])
            n += 1
        for v in self.verifications():
            row = dict.fromkeys(head, "")
            row.update(v, record="verification")
            w.writerow([row[h] for h in head])
            n += 1
        return n

    def close(self):
        """Close the connection."""
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        self.close()


def open_register(cfg, results_dir, readonly=False):
    """Open the register named in config.

    Parameters
    ----------
    cfg : dict
        Configuration (:func:`register_location`).
    results_dir : str or path
        A lot's output folder (its parent is the results root).
    readonly : bool
        For reading only (no migration, no write).

    Returns
    -------
    Register or None
        The open register; None, read only, when it does not exist yet (nothing
        issued: every serial starts at revision 1).

    Raises
    ------
    RegisterError
        The location is refused (a password in it) or the register is unusable (a
        newer schema, no connection).
    """
    loc = register_location(cfg, Path(results_dir).parent)
    kind, target = parse_location(loc)
    if readonly and kind == "sqlite" and not Path(target).is_file():
        return None
    r = Register(loc, readonly=readonly)
    if not r.exists:
        r.close()
        return None
    return r
