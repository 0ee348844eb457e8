"""Where a register is and how each engine is spoken to: locations, secrets, dialects.

Used by :mod:`accelcal.issuance.register_db` (the schema, migrations and the
connection); see its docstring for the rules.  Here: parsing a register location,
keeping a password out of every message (:func:`redact`, :func:`scrub`) and out of
every URL (:func:`check_no_password`), the per-serial advisory lock keys, and the
two dialects (:class:`Dialect` for SQLite, :class:`PostgresDialect` through psycopg 3).
"""
from __future__ import annotations

import hashlib
import os
import re
import sqlite3
from pathlib import Path

#: advisory lock namespace of the register on PostgreSQL (first key of the two-key form)
LOCK_NAMESPACE = 0x41313530          # "A150"


class RegisterError(RuntimeError):
    """The register refuses an operation (conflicting content, unusable location, fault)."""


def parse_location(loc):
    """(dialect name, target) of a register path or URL.

    Parameters
    ----------
    loc : str or path
        SQLite file path, ``sqlite:///abs/path``, ``sqlite:rel/path``, or a libpq URL
        ``postgresql://[user@][host][:port]/dbname[?host=/socket/dir&...]``.

    Returns
    -------
    tuple
        ("sqlite", file path) or ("postgresql", the URL as given).
    """
    s = str(loc)
    if s.startswith(("postgresql://", "postgres://")):
        return "postgresql", s
    if s.startswith("sqlite:///"):
        return "sqlite", s[len("sqlite://"):]
    if s.startswith("sqlite:"):
        return "sqlite", s[len("sqlite:"):]
    return "sqlite", s


_USERINFO_PW = re.compile(r"(://[^:/@?#]*):[^@/?#]*@")
_PARAM_PW = re.compile(r"(password\s*=\s*)('[^']*'|[^&\s]*)", re.I)


def redact(loc):
    """A register location safe for a message or a log.

    Parameters
    ----------
    loc : str or path
        Register path or URL.

    Returns
    -------
    str
        ``loc`` with any password (``user:pw@``, ``password=pw``) replaced by ``***``.
    """
    s = _USERINFO_PW.sub(r"\1:***@", str(loc))
    return _PARAM_PW.sub(r"\1***", s)


def scrub(text):
    """Text of a driver error without a password.

    Parameters
    ----------
    text : str or Exception
        A message (a driver's error).

    Returns
    -------
    str
        The message with URL passwords and ``PGPASSWORD``'s value replaced by ``***``.
    """
    s = redact(str(text))
    pw = os.environ.get("PGPASSWORD")
    return s.replace(pw, "***") if pw else s


def check_no_password(loc):
    """Refuse a PostgreSQL URL that carries a password (config and command line).

    Parameters
    ----------
    loc : str or path
        Register path or URL (a SQLite location passes).

    Raises
    ------
    RegisterError
        The URL carries a password, or is not a valid libpq URL (password redacted).
    """
    kind, url = parse_location(loc)
    if kind != "postgresql":
        return
    try:
        from psycopg.conninfo import conninfo_to_dict

        params = conninfo_to_dict(url)
    except ImportError:
        params = {"password": ""} if redact(url) != url else {}
    except Exception as e:  # malformed URL: libpq's message, scrubbed
        raise RegisterError(f"register {redact(url)}: not a valid PostgreSQL URL: "
                            f"{scrub(e)}") from None
    if "password" in params:
        raise RegisterError(
            f"register {redact(url)}: the URL carries a password; give it to libpq in "
            "the environment (PGPASSWORD) or in ~/.pgpass (PGPASSFILE), never in "
            "config.yaml or on a command line")


def register_location(cfg, results_root):
    """Where the register lives: ``cfg['register']['path']`` (path or URL).

    A relative path is taken relative to the results root (the folder holding
    the lot folders), so by default every results folder has its own register
    next to its lots. For production set an absolute path or URL shared by all
    runs: the register is the laboratory's record, results folders are not.

    Parameters
    ----------
    cfg : dict
        Configuration (``register.path``; default ``.accelcal/register.sqlite``).
    results_root : str or path
        The results root.

    Returns
    -------
    str
        Path or URL of the register.

    Raises
    ------
    RegisterError
        The location is a PostgreSQL URL carrying a password (or not a valid one).
    """
    p = cfg.get("register", {}).get("path", ".accelcal/register.sqlite")
    check_no_password(p)   # a password in config.yaml is refused before anything runs
    kind, target = parse_location(p)
    if kind != "sqlite" or Path(target).is_absolute():
        return p
    return str(Path(results_root) / target)


def lock_keys(lot, serial):
    """The two int4 keys of the advisory lock of one serial.

    Parameters
    ----------
    lot, serial : str
        The serial's lot id and serial name.

    Returns
    -------
    tuple of int
        (:data:`LOCK_NAMESPACE`, the first 4 bytes of sha256("lot/serial") as int4).
    """
    h = hashlib.sha256(f"{lot}/{serial}".encode()).digest()
    return LOCK_NAMESPACE, int.from_bytes(h[:4], "big", signed=True)


class Dialect:
    """SQLite: ``?`` placeholders, the file's write lock, no per-serial lock."""

    name = "sqlite"
    placeholder = "?"
    begin = "BEGIN IMMEDIATE"    # take the write lock up front (no lost updates)
    retryable = ()

    def sql(self, text):
        """The query for this engine.

        Parameters
        ----------
        text : str
            SQL with ``?`` placeholders.

        Returns
        -------
        str
            The SQL with this engine's placeholders.
        """
        return text if self.placeholder == "?" else text.replace("?", self.placeholder)

    def order(self, *cols):
        """ORDER BY list sorting text by code point (as SQLite's BINARY collation).

        Parameters
        ----------
        *cols : str
            Column names.

        Returns
        -------
        str
            The ORDER BY list.
        """
        return ", ".join(cols)

    def lock_serial(self, execute, lot, serial):
        """Take the serial's lock: nothing to take, BEGIN IMMEDIATE holds the whole file.

        Parameters
        ----------
        execute : callable
            ``execute(sql, params)`` of the connection.
        lot, serial : str
            The serial.
        """

    def lock_migrations(self, execute):
        """Take the migration lock: nothing to take, BEGIN IMMEDIATE holds the file.

        Parameters
        ----------
        execute : callable
            ``execute(sql, params)`` of the connection.
        """

    def connect(self, target, readonly):
        """A DB-API connection in autocommit mode (transactions are explicit).

        Parameters
        ----------
        target : str
            SQLite file path, or the PostgreSQL URL.
        readonly : bool
            Open for reading only.

        Returns
        -------
        connection
            sqlite3 or psycopg connection.
        """
        if readonly:   # chunk jobs: read to pick revisions, never write (one writer per run)
            uri = Path(target).resolve().as_uri() + "?mode=ro"
            db = sqlite3.connect(uri, uri=True, timeout=60, isolation_level=None)
        else:
            Path(target).parent.mkdir(parents=True, exist_ok=True)
            db = sqlite3.connect(target, timeout=60, isolation_level=None)
        db.execute("PRAGMA busy_timeout = 60000")
        return db

    def has_table(self, execute, name):
        """Whether table ``name`` exists.

        Parameters
        ----------
        execute : callable
            ``execute(sql, params)`` of the connection.
        name : str
            Table name.

        Returns
        -------
        bool
        """
        return execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                       (name,)).fetchone() is not None

    def describe(self, target):
        """The location for messages.

        Parameters
        ----------
        target : str
            File path or URL.

        Returns
        -------
        str
            ``target``, any password redacted.
        """
        return str(target)


class PostgresDialect(Dialect):
    """PostgreSQL through psycopg 3: ``%s`` placeholders, advisory locks, retries."""

    name = "postgresql"
    placeholder = "%s"
    begin = "BEGIN ISOLATION LEVEL READ COMMITTED"

    def __init__(self):
        import psycopg

        self.psycopg = psycopg
        self.retryable = (psycopg.errors.SerializationFailure,
                          psycopg.errors.DeadlockDetected)

    def order(self, *cols):
        """As :meth:`Dialect.order`, text columns with ``COLLATE "C"``.

        Parameters
        ----------
        *cols : str
            Column names.

        Returns
        -------
        str
        """
        return ", ".join(f'{c} COLLATE "C"' if c not in ("revision",) else c for c in cols)

    def lock_serial(self, execute, lot, serial):
        """The transaction-level advisory lock of (lot, serial) (:func:`lock_keys`).

        Parameters
        ----------
        execute : callable
            ``execute(sql, params)`` of the connection.
        lot, serial : str
            The serial.
        """
        execute("SELECT pg_advisory_xact_lock(?, ?)", lock_keys(lot, serial))

    def lock_migrations(self, execute):
        """The advisory lock of the schema (namespace, 0): one migrating run at a time.

        Parameters
        ----------
        execute : callable
            ``execute(sql, params)`` of the connection.
        """
        execute("SELECT pg_advisory_xact_lock(?, ?)", (LOCK_NAMESPACE, 0))

    def connect(self, target, readonly):
        """A psycopg connection (autocommit; READ ONLY sessions for readers).

        Parameters
        ----------
        target : str
            libpq URL without a password.
        readonly : bool
            Open for reading only.

        Returns
        -------
        psycopg.Connection

        Raises
        ------
        RegisterError
            A password in the URL, or no connection (server down, wrong password).
        """
        check_no_password(target)
        try:
            db = self.psycopg.connect(target, autocommit=True, connect_timeout=20,
                                      application_name="accelcal-register")
        except self.psycopg.Error as e:
            raise RegisterError(f"cannot connect to the register {redact(target)}: "
                                f"{scrub(e).strip()}") from None
        # a writer waiting for another run's lock gives up loudly after 10 minutes
        db.execute("SET lock_timeout = '600s'")
        if readonly:
            db.execute("SET SESSION CHARACTERISTICS AS TRANSACTION READ ONLY")
        return db

    def has_table(self, execute, name):
        """Whether table ``name`` exists (in the search path).

        Parameters
        ----------
        execute : callable
            ``execute(sql, params)`` of the connection.
        name : str
            Table name.

        Returns
        -------
        bool
        """
        return execute("SELECT to_regclass(?) IS NOT NULL", (name,)).fetchone()[0]

    def describe(self, target):
        """The URL for messages, any password redacted.

        Parameters
        ----------
        target : str
            libpq URL.

        Returns
        -------
        str
        """
        return redact(target)


def dialect_for(kind):
    """The engine of a register.

    Parameters
    ----------
    kind : str
        "sqlite" or "postgresql" (:func:`parse_location`).

    Returns
    -------
    Dialect
        :class:`Dialect` or :class:`PostgresDialect` (psycopg imported only then).
    """
    if kind == "sqlite":
        return Dialect()
    try:
        return PostgresDialect()
    except ImportError:
        raise RegisterError("register URL is PostgreSQL but psycopg is not installed "
                            "(requirements.txt pins it: make env)") from None
