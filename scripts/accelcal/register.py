"""Register of issued certificates (SQLite; schema portable to PostgreSQL)."""
from __future__ import annotations

import sqlite3
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS certificates (
    certificate_id TEXT PRIMARY KEY,
    lot TEXT NOT NULL,
    serial TEXT NOT NULL,
    revision INTEGER NOT NULL,
    content_sha256 TEXT NOT NULL,
    pdf_sha256 TEXT NOT NULL,
    issue_date TEXT NOT NULL,
    supersedes TEXT,
    superseded_by TEXT,
    UNIQUE (lot, serial, revision)
);
"""


class Register:
    def __init__(self, path):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(str(path), timeout=60, isolation_level=None)
        self.db.execute("PRAGMA busy_timeout = 60000")
        self.db.executescript(SCHEMA)

    def current(self, lot, serial):
        return self.db.execute(
            "SELECT certificate_id, revision, content_sha256 FROM certificates WHERE lot=? AND "
            "serial=? AND superseded_by IS NULL ORDER BY revision DESC LIMIT 1",
            (lot, serial)).fetchone()

    def revision_for(self, lot, serial, content_sha):
        """(revision, superseded id or None) for results with ``content_sha``."""
        cur = self.current(lot, serial)
        if cur is None:
            return 1, None
        cid, rev, sha = cur
        if sha == content_sha:
            row = self.db.execute("SELECT supersedes FROM certificates WHERE certificate_id=?",
                                  (cid,)).fetchone()
            return rev, row[0]
        return rev + 1, cid

    def record(self, lot, serial, rev, cid, content_sha, pdf_sha, issue_date, supersedes):
        self.db.execute("BEGIN IMMEDIATE")
        try:
            row = self.db.execute("SELECT pdf_sha256 FROM certificates WHERE certificate_id=?",
                                  (cid,)).fetchone()
            if row is None:
                self.db.execute("INSERT INTO certificates VALUES (?,?,?,?,?,?,?,?,NULL)",
                                (cid, lot, serial, rev, content_sha, pdf_sha, issue_date,
                                 supersedes))
                if supersedes:
                    self.db.execute("UPDATE certificates SET superseded_by=? WHERE "
                                    "certificate_id=?", (cid, supersedes))
            self.db.execute("COMMIT")
        except BaseException:
            self.db.execute("ROLLBACK")
            raise

    def close(self):
        self.db.close()


def open_register(cfg, results_dir):
    """Open the register named in config (relative paths: under the results root)."""
    p = cfg.get("register", {}).get("path", "register.sqlite")
    p = Path(p)
    if not p.is_absolute():
        p = Path(results_dir).parent / p
    return Register(p)
