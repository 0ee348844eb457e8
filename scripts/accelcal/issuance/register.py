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

The register is addressed by a path or URL (``sqlite:///abs/path``,
``sqlite:relative/path``; ``postgresql://...`` is reserved: the SQL below uses
only standard types and statements, the paramstyle and the transaction start
are the only dialect-specific parts, see :class:`Dialect`).
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import sqlite3
from pathlib import Path

ID_KEYS = ("certificate_id", "revision", "supersedes")
#: provenance fields that name the software, not the statement (excluded from the hash)
SOFTWARE_KEYS = ("software_version", "templates_sha256", "code_sha256")
SCHEMA_VERSION = "3"

SCHEMA = [
    """CREATE TABLE IF NOT EXISTS certificates (
    certificate_id   VARCHAR(300) PRIMARY KEY,
    lot              VARCHAR(120) NOT NULL,
    serial           VARCHAR(120) NOT NULL,
    revision         INTEGER NOT NULL,
    content_sha256   CHAR(64) NOT NULL,
    pdf_sha256       CHAR(64) NOT NULL,
    issue_date       CHAR(10) NOT NULL,
    supersedes       VARCHAR(300),
    superseded_by    VARCHAR(300),
    software_version VARCHAR(200),
    recorded_utc     VARCHAR(32) NOT NULL,
    withdrawn_utc    VARCHAR(32),
    withdrawn_reason VARCHAR(2000),
    UNIQUE (lot, serial, revision)
)""",
    """CREATE TABLE IF NOT EXISTS verifications (
    certificate_id   VARCHAR(300) NOT NULL,
    software_version VARCHAR(200) NOT NULL,
    code_sha256      CHAR(64) NOT NULL,
    recorded_utc     VARCHAR(32) NOT NULL,
    PRIMARY KEY (certificate_id, software_version, code_sha256)
)""",
    """CREATE TABLE IF NOT EXISTS register_info (
    name  VARCHAR(60) PRIMARY KEY,
    value VARCHAR(200) NOT NULL
)""",
]
# columns added after the first register version: (name, declaration for ALTER TABLE)
MIGRATIONS = (("pdf_sha256", "CHAR(64) NOT NULL DEFAULT ''"),
              ("superseded_by", "VARCHAR(300)"),
              ("software_version", "VARCHAR(200)"),
              ("recorded_utc", "VARCHAR(32) NOT NULL DEFAULT ''"),
              ("withdrawn_utc", "VARCHAR(32)"),
              ("withdrawn_reason", "VARCHAR(2000)"))
COLUMNS = ("certificate_id", "lot", "serial", "revision", "content_sha256", "pdf_sha256",
           "issue_date", "supersedes", "superseded_by", "software_version", "recorded_utc",
           "withdrawn_utc", "withdrawn_reason")


class RegisterError(RuntimeError):
    """The register refuses an operation (conflicting content, unsupported URL)."""


def certificate_id(lot, serial, revision):
    """Deterministic certificate id ``CAL/<lot>/<serial>/R<revision>``."""
    return f"CAL/{lot}/{serial}/R{int(revision)}"


def statement(res):
    """What a certificate states: results.json without its id and software fields.

    Kept: values, uncertainties, verdicts, flags and notes, the inputs (names
    and sha256), the configuration hash (test programme, limits, decision rule,
    uncertainty settings: the method), the method texts.  Removed: ``certificate_id``,
    ``revision``, ``supersedes`` and ``provenance.software_version`` /
    ``templates_sha256`` / ``code_sha256`` (docs/certificates.md, "The statement").
    """
    body = {k: v for k, v in res.items() if k not in ID_KEYS}
    prov = body.get("provenance")
    if isinstance(prov, dict):
        body["provenance"] = {k: v for k, v in prov.items() if k not in SOFTWARE_KEYS}
    return body


def legacy_content_sha256(res, software_version):
    """The content hash of registers before schema 2 (whole provenance, version included)
    of ``res`` as version ``software_version`` would have written it."""
    body = {k: v for k, v in res.items() if k not in ID_KEYS}
    body["provenance"] = {**body["provenance"], "software_version": software_version}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def content_sha256(res):
    """sha256 (hex) of the statement of a results.json (:func:`statement`).

    Canonical JSON (sorted keys, no whitespace, NaN forbidden), so the hash
    does not depend on the formatting of results.json.
    """
    body = statement(res)
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


class Dialect:
    """What differs between database engines: placeholder style and locking."""

    name = "sqlite"
    placeholder = "?"
    begin = "BEGIN IMMEDIATE"   # take the write lock up front (no lost updates)

    def sql(self, text):
        return text if self.placeholder == "?" else text.replace("?", self.placeholder)


def _utc_now():
    # the register (not the certificate) records when an entry was written
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def parse_location(loc):
    """(dialect name, target) of a register path or URL."""
    s = str(loc)
    if s.startswith(("postgresql://", "postgres://")):
        return "postgresql", s
    if s.startswith("sqlite:///"):
        return "sqlite", s[len("sqlite://"):]
    if s.startswith("sqlite:"):
        return "sqlite", s[len("sqlite:"):]
    return "sqlite", s


class Register:
    """The register of issued certificates.

    Parameters
    ----------
    location : str or path
        SQLite file path, ``sqlite:`` URL, or (reserved) ``postgresql://`` URL.
    """

    def __init__(self, location, readonly=False):
        kind, target = parse_location(location)
        if kind == "postgresql":
            try:
                import psycopg  # noqa: F401
            except ImportError:
                raise RegisterError(
                    "register URL is PostgreSQL but no PostgreSQL driver (psycopg) is "
                    "installed; the schema and queries are portable, add the driver and a "
                    "connect() here") from None
            raise RegisterError("PostgreSQL registers are not wired up yet")
        self.dialect = Dialect()
        self.location = target
        self.readonly = readonly
        if readonly:  # chunk jobs: read to pick revisions, never write (one writer per run)
            uri = Path(target).resolve().as_uri() + "?mode=ro"
            self.db = sqlite3.connect(uri, uri=True, timeout=60, isolation_level=None)
            self.db.execute("PRAGMA busy_timeout = 60000")
            return
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(target, timeout=60, isolation_level=None)
        self.db.execute("PRAGMA busy_timeout = 60000")
        self._tx(lambda: [self._x(s) for s in SCHEMA] + [self._migrate()]
                 + [self._x("INSERT INTO register_info (name, value) SELECT ?, ? WHERE NOT "
                            "EXISTS (SELECT 1 FROM register_info WHERE name = ?)",
                            ("schema_version", SCHEMA_VERSION, "schema_version")),
                    # a register migrated above now has this version's columns
                    self._x("UPDATE register_info SET value = ? WHERE name = ?",
                            (SCHEMA_VERSION, "schema_version"))])

    def _migrate(self):
        """Add columns missing from a register created by an earlier version (kept rows)."""
        cur = self._x("SELECT * FROM certificates WHERE 1 = 0")   # portable: DB-API description
        have = {d[0] for d in cur.description}
        for col, decl in MIGRATIONS:
            if col not in have:
                self._x(f"ALTER TABLE certificates ADD COLUMN {col} {decl}")
        self._x("CREATE INDEX IF NOT EXISTS certificates_pdf ON certificates (pdf_sha256)")

    # -- plumbing ---------------------------------------------------------------------------
    def _x(self, sql, params=()):
        return self.db.execute(self.dialect.sql(sql), params)

    _depth = 0

    def _tx(self, fn):
        """``fn()`` in a write transaction; nested calls join the outer one."""
        if self._depth:
            return fn()
        self.db.execute(self.dialect.begin)
        self._depth += 1
        try:
            out = fn()
            self.db.execute("COMMIT")
            return out
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        finally:
            self._depth -= 1

    def _row(self, r):
        return None if r is None else dict(zip(COLUMNS, r))

    # -- queries ----------------------------------------------------------------------------
    def get(self, cid):
        """The entry of certificate ``cid`` as a dict, or None."""
        return self._row(self._x(f"SELECT {', '.join(COLUMNS)} FROM certificates "
                                 "WHERE certificate_id = ?", (cid,)).fetchone())

    def by_pdf(self, pdf_sha):
        """Entries whose recorded PDF has sha256 ``pdf_sha``."""
        return [self._row(r) for r in self._x(
            f"SELECT {', '.join(COLUMNS)} FROM certificates WHERE pdf_sha256 = ?",
            (pdf_sha,)).fetchall()]

    def current(self, lot, serial):
        """The latest (not superseded) entry of a serial, or None."""
        return self._row(self._x(
            f"SELECT {', '.join(COLUMNS)} FROM certificates WHERE lot = ? AND serial = ? "
            "ORDER BY revision DESC LIMIT 1", (lot, serial)).fetchone())

    def entries(self, lot=None, serial=None, current_only=False):
        """All entries (optionally of one lot / serial), ordered by lot, serial, revision."""
        where, params = [], []
        if lot is not None:
            where.append("lot = ?")
            params.append(lot)
        if serial is not None:
            where.append("serial = ?")
            params.append(serial)
        if current_only:
            where.append("superseded_by IS NULL")
        sql = f"SELECT {', '.join(COLUMNS)} FROM certificates"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY lot, serial, revision"
        return [self._row(r) for r in self._x(sql, tuple(params)).fetchall()]

    # -- issuing ----------------------------------------------------------------------------
    def record(self, lot, serial, rev, cid, content_sha, pdf_sha, issue_date, supersedes,
               software_version=None, legacy_sha=None):
        """Enter an issued certificate (idempotent for an unchanged rerun).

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
            row = self.get(cid)
            if row is not None:
                if legacy_sha is not None and row["content_sha256"] == legacy_sha:
                    # entered by a version that hashed the whole provenance: same statement
                    self._x("UPDATE certificates SET content_sha256 = ? WHERE certificate_id "
                            "= ?", (content_sha, cid))
                    row["content_sha256"] = content_sha
                if row["content_sha256"] != content_sha:
                    raise RegisterError(f"{cid} is already registered with other content; "
                                        "rerun to issue a new revision")
                return "unchanged" if row["pdf_sha256"] == pdf_sha else "pdf-differs"
            cur = self.current(lot, serial)
            if (cur["certificate_id"] if cur else None) != supersedes:
                raise RegisterError(f"{cid}: expected to supersede {supersedes}, but the "
                                    f"current entry is {cur and cur['certificate_id']}")
            self._x(f"INSERT INTO certificates ({', '.join(COLUMNS)}) VALUES "
                    f"({', '.join('?' * len(COLUMNS))})",
                    (cid, lot, serial, int(rev), content_sha, pdf_sha, issue_date, supersedes,
                     None, software_version, _utc_now(), None, None))
            if supersedes:
                self._x("UPDATE certificates SET superseded_by = ? WHERE certificate_id = ?",
                        (cid, supersedes))
            return "issued"

        return self._tx(work)

    def withdraw(self, lot, serial, reason):
        """Withdraw the serial's current certificate (its serial is now rejected).

        Returns the certificate id withdrawn, or None when the serial has no entry
        or its current one is already withdrawn.  The row is kept (its PDF hash
        still identifies a copy); ``reason`` says why (at most 2,000 characters).
        """
        def work():
            cur = self.current(lot, serial)
            if cur is None or cur["withdrawn_utc"]:
                return None
            self._x("UPDATE certificates SET withdrawn_utc = ?, withdrawn_reason = ? WHERE "
                    "certificate_id = ?", (_utc_now(), str(reason)[:2000],
                                           cur["certificate_id"]))
            return cur["certificate_id"]

        return self._tx(work)

    def reverified(self, cid, software_version, code_sha256=""):
        """Record that ``cid`` was re-verified (same statement) with this software."""
        def work():
            have = self._x("SELECT 1 FROM verifications WHERE certificate_id = ? AND "
                           "software_version = ? AND code_sha256 = ?",
                           (cid, software_version, code_sha256)).fetchone()
            if have is None:
                self._x("INSERT INTO verifications (certificate_id, software_version, "
                        "code_sha256, recorded_utc) VALUES (?, ?, ?, ?)",
                        (cid, software_version, code_sha256, _utc_now()))
                return True
            return False

        return self._tx(work)

    def verifications(self, cid=None):
        """Re-verifications recorded (all, or of one certificate), oldest first."""
        sql = ("SELECT certificate_id, software_version, code_sha256, recorded_utc FROM "
               "verifications" + (" WHERE certificate_id = ?" if cid else "")
               + " ORDER BY recorded_utc, certificate_id, software_version")
        cols = ("certificate_id", "software_version", "code_sha256", "recorded_utc")
        return [dict(zip(cols, r)) for r in self._x(sql, (cid,) if cid else ()).fetchall()]

    def transaction(self, fn):
        """Run ``fn()`` in one write transaction (all or nothing)."""
        return self._tx(fn)

    # -- verification -----------------------------------------------------------------------
    def verify_pdf(self, pdf):
        """Check a certificate PDF against the register.

        Checks: the PDF's sha256 is the one recorded for its id; the embedded
        results.json (if any) has the recorded content hash and names the same
        id; the certificate has not been superseded.

        Returns
        -------
        dict
            ``ok`` (bool), ``certificate_id``, ``checks`` (list of
            ``{"check", "ok", "detail"}``), ``entry`` (register row or None).
        """
        from . import cert_pdf

        data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
        pdf_sha = hashlib.sha256(data).hexdigest()
        checks = []

        def check(name, ok, detail):
            checks.append({"check": name, "ok": bool(ok), "detail": detail})

        res = None
        try:
            att = cert_pdf.pdf_attachments(data)
        except Exception as e:  # not a PDF, or damaged
            att = {}
            check("readable PDF", False, f"cannot read the PDF: {e}")
        if "results.json" in att:
            try:
                res = json.loads(att["results.json"][0])
            except ValueError as e:
                check("embedded results.json", False, f"not valid JSON: {e}")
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
        if res is not None:
            csha = content_sha256(res)
            check("embedded results", csha == entry["content_sha256"],
                  "content hash of the embedded results.json matches" if csha ==
                  entry["content_sha256"] else f"content hash {csha} differs from the "
                  f"registered {entry['content_sha256']}")
        else:
            check("embedded results", False, "no results.json embedded in the PDF")
        if isinstance(res, dict):
            rev_ok = res.get("revision") == entry["revision"]
            check("revision", rev_ok, f"revision {entry['revision']}" if rev_ok else
                  f"embedded revision {res.get('revision')} differs from the registered "
                  f"{entry['revision']}")
        check(*_signature_check(data, res))
        sup, wd = entry["superseded_by"], entry.get("withdrawn_utc")
        check("current", sup is None and not wd,
              f"superseded by {sup}; this certificate is withdrawn" if sup
              else f"withdrawn {wd}: {entry.get('withdrawn_reason') or 'no reason recorded'}"
              if wd else "not superseded, not withdrawn")
        return {"ok": all(c["ok"] for c in checks), "certificate_id": entry["certificate_id"],
                "pdf_sha256": pdf_sha, "checks": checks, "entry": entry}

    def close(self):
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        self.close()


def _signature_check(data, res):
    """("signature", ok, detail): the PDF signature against results.json ``signature``.

    Signed: exactly the PAdES signature(s) pyHanko validates as intact, valid and
    covering the whole file, made with the signer certificate whose sha256
    results.json records.  Unsigned draft: no signature in the file (reported as
    such; a draft is not an issued, signed certificate).
    """
    from . import cert_pdf, cert_signing

    rec = (res or {}).get("signature") if isinstance(res, dict) else None
    status = (rec or {}).get("status")
    try:
        sigs = cert_signing.validate_signatures(data)
    except Exception as e:  # damaged signature dictionary, unreadable CMS
        return "signature", False, f"cannot validate the signature: {e}"
    if status == cert_pdf.SIGNED:
        if not sigs:
            return "signature", False, "results.json says signed, but the PDF has no signature"
        bad = [s for s in sigs if not s["ok"]]
        if bad:
            b = bad[0]
            return "signature", False, (f"signature {b['field']} not valid (intact "
                                        f"{b['intact']}, valid {b['valid']}, coverage "
                                        f"{b['coverage']})")
        want = rec.get("certificate_sha256")
        last = sigs[-1]
        if last["signer"]["certificate_sha256"] != want:
            return "signature", False, (f"signed by {last['signer']['subject']} (certificate "
                                        f"sha256 {last['signer']['certificate_sha256']}), "
                                        f"not the recorded signer certificate {want}")
        return "signature", True, (f"{rec.get('level')} by {last['signer']['subject']}, "
                                   f"signed {last['signing_time']}, covers the whole file"
                                   + (", timestamped" if last["timestamp"] else ""))
    if sigs:
        return "signature", False, "the PDF carries a signature but results.json has no " \
                                   "signed status"
    return "signature", True, f"no signature: {status or 'no signature status'} (not signed)"


def register_location(cfg, results_root):
    """Where the register lives: ``cfg['register']['path']`` (path or URL).

    A relative path is taken relative to the results root (the folder holding
    the lot folders), so by default every results folder has its own register
    next to its lots. For production set an absolute path or URL shared by all
    runs: the register is the laboratory's record, results folders are not.
    """
    p = cfg.get("register", {}).get("path", ".accelcal/register.sqlite")
    kind, target = parse_location(p)
    if kind != "sqlite" or Path(target).is_absolute():
        return p
    return str(Path(results_root) / target)


def open_register(cfg, results_dir, readonly=False):
    """Open the register named in config; ``results_dir`` is a lot's output folder.

    ``readonly``: for reading only; None when the register does not exist yet
    (nothing issued: every serial starts at revision 1).
    """
    loc = register_location(cfg, Path(results_dir).parent)
    kind, target = parse_location(loc)
    if readonly and kind == "sqlite" and not Path(target).is_file():
        return None
    return Register(loc, readonly=readonly)
