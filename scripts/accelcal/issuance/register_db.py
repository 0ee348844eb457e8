"""The register's database: one schema, versioned migrations, SQLite or PostgreSQL.

:mod:`accelcal.issuance.register` states the rules of the register; this module holds what
it needs from a database, identical for both engines:

* **One schema, versioned migrations** (:data:`MIGRATIONS`).  Each migration is a
  numbered list of portable steps (``CREATE TABLE IF NOT EXISTS``, ``ADD COLUMN``
  when absent, ``CREATE INDEX IF NOT EXISTS``); a register records the migrations
  applied to it in ``schema_migrations`` and its version in ``register_info``.
  Opening a register for writing applies the missing ones in one transaction (on
  PostgreSQL under an advisory lock, so two runs that open a new register at once
  do not both create it).  A register of a newer version than this software is
  refused, never downgraded.
* **The same queries**: written once with ``?`` placeholders; :class:`Dialect`
  swaps the placeholder, the transaction start, the per-serial lock and the
  binary ordering of text (PostgreSQL sorts by the database's collation otherwise).
* **Locks and retries** (PostgreSQL): every write of a serial's entries takes a
  transaction-level advisory lock on (lot, serial), which covers all the ids of
  that serial (``CAL/<lot>/<serial>/R<n>``); READ COMMITTED then shows each writer
  what the other one committed.  A serialization failure or a deadlock rolls the
  whole transaction back and runs it again (:data:`RETRIES`).  SQLite takes the
  file's write lock at ``BEGIN IMMEDIATE``.
* **Secrets**: a PostgreSQL URL must not carry a password (refused, from
  config.yaml and from a command line alike); libpq takes it from ``PGPASSWORD``,
  ``PGPASSFILE`` or ``~/.pgpass``.  Every message that names a register goes
  through :func:`redact`, every driver error through :func:`scrub`.
"""
from __future__ import annotations

import datetime as _dt
import sqlite3
import time

from .register_engines import (  # noqa: F401 - the register's names, in one place
    LOCK_NAMESPACE,
    Dialect,
    PostgresDialect,
    RegisterError,
    check_no_password,
    dialect_for,
    lock_keys,
    parse_location,
    redact,
    scrub,
)

#: schema version this software writes (the last migration)
SCHEMA_VERSION = 4
#: attempts of a transaction that hit a serialization failure or a deadlock
RETRIES = 5

COLUMNS = ("certificate_id", "lot", "serial", "revision", "content_sha256", "pdf_sha256",
           "issue_date", "supersedes", "superseded_by", "software_version", "recorded_utc",
           "withdrawn_utc", "withdrawn_reason", "dcc_sha256")
VERIFICATION_COLUMNS = ("certificate_id", "software_version", "code_sha256", "recorded_utc")
#: what a column added by a later migration reads as in a register not yet migrated
ABSENT = {"pdf_sha256": "''", "recorded_utc": "''", "dcc_sha256": "''"}
#: fixed-width columns: PostgreSQL pads CHAR(n) with blanks, SQLite does not
CHAR_COLUMNS = {"content_sha256", "pdf_sha256", "issue_date", "dcc_sha256", "code_sha256"}

# (version, description, steps); a step is SQL text or ("column", table, name, declaration)
MIGRATIONS = (
    (1, "certificates and register info", [
        """CREATE TABLE IF NOT EXISTS certificates (
    certificate_id   VARCHAR(300) PRIMARY KEY,
    lot              VARCHAR(120) NOT NULL,
    serial           VARCHAR(120) NOT NULL,
    revision         INTEGER NOT NULL,
    content_sha256   CHAR(64) NOT NULL,
    issue_date       CHAR(10) NOT NULL,
    supersedes       VARCHAR(300),
    UNIQUE (lot, serial, revision)
)""",
        """CREATE TABLE IF NOT EXISTS register_info (
    name  VARCHAR(60) PRIMARY KEY,
    value VARCHAR(200) NOT NULL
)"""]),
    (2, "PDF hash, supersession, software, re-verifications", [
        ("column", "certificates", "pdf_sha256", "CHAR(64) NOT NULL DEFAULT ''"),
        ("column", "certificates", "superseded_by", "VARCHAR(300)"),
        ("column", "certificates", "software_version", "VARCHAR(200)"),
        ("column", "certificates", "recorded_utc", "VARCHAR(32) NOT NULL DEFAULT ''"),
        """CREATE TABLE IF NOT EXISTS verifications (
    certificate_id   VARCHAR(300) NOT NULL,
    software_version VARCHAR(200) NOT NULL,
    code_sha256      CHAR(64) NOT NULL,
    recorded_utc     VARCHAR(32) NOT NULL,
    PRIMARY KEY (certificate_id, software_version, code_sha256)
)""",
        "CREATE INDEX IF NOT EXISTS certificates_pdf ON certificates (pdf_sha256)"]),
    (3, "withdrawals", [
        ("column", "certificates", "withdrawn_utc", "VARCHAR(32)"),
        ("column", "certificates", "withdrawn_reason", "VARCHAR(2000)")]),
    (4, "DCC hash (issue 25)", [
        ("column", "certificates", "dcc_sha256", "CHAR(64) NOT NULL DEFAULT ''")]),
)
MIGRATIONS_TABLE = """CREATE TABLE IF NOT EXISTS schema_migrations (
    version     INTEGER PRIMARY KEY,
    description VARCHAR(200) NOT NULL,
    applied_utc VARCHAR(32) NOT NULL
)"""


def utc_now():
    """Now, as the register records it.

    Returns
    -------
    str
        UTC time ``YYYY-MM-DDTHH:MM:SSZ``.
    """
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


class Connection:
    """A register connection: portable execute, explicit transactions, retries.

    Parameters
    ----------
    location : str or path
        Register path or URL (:func:`parse_location`).
    readonly : bool
        Open for reading only (never migrates, never writes).
    """

    def __init__(self, location, readonly=False):
        kind, target = parse_location(location)
        self.dialect = dialect_for(kind)
        self.target = target
        self.where = self.dialect.describe(target)
        self.readonly = readonly
        self.db = self.dialect.connect(target, readonly)
        self._depth = 0
        self.columns = set()

    def x(self, sql, params=()):
        """Execute one statement.

        Parameters
        ----------
        sql : str
            SQL with ``?`` placeholders.
        params : tuple
            Its parameters.

        Returns
        -------
        cursor
        """
        try:
            return self.db.execute(self.dialect.sql(sql), params)
        except self._driver_errors() as e:
            if self._depth or isinstance(e, self.dialect.retryable):
                raise   # _tx rolls back, retries or reports
            raise RegisterError(f"register {self.where}: {scrub(e).strip()}") from None

    def _driver_errors(self):
        return (sqlite3.Error,) if self.dialect.name == "sqlite" else \
            (self.dialect.psycopg.Error,)

    def tx(self, fn):
        """``fn()`` in one write transaction (all or nothing); nested calls join it.

        Parameters
        ----------
        fn : callable
            The transaction's work (may run again after a serialization failure).

        Returns
        -------
        object
            What ``fn`` returns.

        Notes
        -----

        On PostgreSQL a serialization failure or a deadlock runs ``fn`` again in a
        new transaction (up to :data:`RETRIES` times); any other driver error --
        server gone, connection dropped -- rolls back and raises
        :class:`RegisterError` naming the register (password scrubbed).
        """
        if self._depth:
            return fn()
        for attempt in range(1, RETRIES + 1):
            try:
                return self._once(fn)
            except self.dialect.retryable as e:
                if attempt == RETRIES:
                    raise RegisterError(f"register {self.where}: gave up after {RETRIES} "
                                        f"attempts: {scrub(e).strip()}") from None
                time.sleep(0.05 * attempt)
            except self._driver_errors() as e:
                raise RegisterError(
                    f"register {self.where}: the transaction failed and was rolled back "
                    f"(nothing of it is entered; the next run enters it): "
                    f"{type(e).__name__}: {scrub(e).strip()}") from None

    def _once(self, fn):
        self.db.execute(self.dialect.begin)
        self._depth += 1
        try:
            out = fn()
            self.db.execute("COMMIT")
            return out
        except BaseException:
            try:
                self.db.execute("ROLLBACK")
            except Exception:  # noqa: BLE001 - connection gone: the server rolled back
                pass
            raise
        finally:
            self._depth -= 1

    def lock_serial(self, lot, serial):
        """Take the serial's lock for the current transaction (PostgreSQL).

        Parameters
        ----------
        lot, serial : str
            The serial.
        """
        self.dialect.lock_serial(self.x, lot, serial)

    def version(self):
        """The register's schema version.

        Returns
        -------
        int
            0 when none is recorded, or no register yet.
        """
        if not self.dialect.has_table(self.x, "register_info"):
            return 0
        row = self.x("SELECT value FROM register_info WHERE name = ?",
                     ("schema_version",)).fetchone()
        return int(row[0]) if row else 0

    def migrate(self):
        """Apply the migrations the register lacks (one transaction); refuse a newer one."""
        def work():
            self.dialect.lock_migrations(self.x)
            self.x(MIGRATIONS_TABLE)
            have = self.version()
            if have > SCHEMA_VERSION:
                raise RegisterError(f"register {self.where} has schema version {have}, "
                                    f"newer than this software's {SCHEMA_VERSION}: update "
                                    "the software, never the register")
            for version, what, steps in MIGRATIONS:
                if version <= have:
                    continue
                for step in steps:
                    self._step(step)
                self.x("INSERT INTO schema_migrations (version, description, applied_utc) "
                       "VALUES (?, ?, ?) ON CONFLICT (version) DO NOTHING",
                       (version, what, utc_now()))
            self.x("DELETE FROM register_info WHERE name = ?", ("schema_version",))
            self.x("INSERT INTO register_info (name, value) VALUES (?, ?)",
                   ("schema_version", str(SCHEMA_VERSION)))

        self.tx(work)
        self.load_columns()

    def _step(self, step):
        if isinstance(step, str):
            self.x(step)
            return
        _, table, col, decl = step
        cur = self.x(f"SELECT * FROM {table} WHERE 1 = 0")   # portable: DB-API description
        if col not in {d[0] for d in cur.description}:
            self.x(f"ALTER TABLE {table} ADD COLUMN {col} {decl}")

    def load_columns(self):
        """Note which register columns exist (a read-only register may be older)."""
        cur = self.x("SELECT * FROM certificates WHERE 1 = 0")
        self.columns = {d[0] for d in cur.description}

    def select_list(self):
        """SELECT list of :data:`COLUMNS`.

        Returns
        -------
        str
            Column list; columns the register lacks read as their defaults.
        """
        return ", ".join(c if c in self.columns else f"{ABSENT.get(c, 'NULL')} AS {c}"
                         for c in COLUMNS)

    def close(self):
        """Close the connection."""
        self.db.close()


def clean_row(cols, r):
    """A row as a dict; CHAR(n) values without PostgreSQL's blank padding.

    Parameters
    ----------
    cols : sequence of str
        Column names, in the row's order.
    r : tuple or None
        A row as the driver returns it.

    Returns
    -------
    dict or None
        ``{column: value}``, None for no row.
    """
    if r is None:
        return None
    return {c: v.rstrip(" ") if c in CHAR_COLUMNS and isinstance(v, str) else v
            for c, v in zip(cols, r)}
