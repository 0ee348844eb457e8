"""What identifies a certificate: its id and the content hash of what it states.

Split from :mod:`accelcal.issuance.register` (which re-exports these names; its
docstring gives the rules, ISO/IEC 17025 §7.8.8).  The id is deterministic,
``CAL/<lot>/<serial>/R<revision>`` (:func:`certificate_id`); the content hash is the
sha256 of the certificate's statement (:func:`statement`, :func:`content_sha256`):
results.json without the fields that name the certificate or the software, so an
unchanged rerun, with the same or a new software version, gives the same hash.
"""
from __future__ import annotations

import hashlib
import json

ID_KEYS = ("certificate_id", "revision", "supersedes")
#: provenance fields that name the software, not the statement (excluded from the hash)
SOFTWARE_KEYS = ("software_version", "templates_sha256", "code_sha256")


def certificate_id(lot, serial, revision):
    """Deterministic certificate id ``CAL/<lot>/<serial>/R<revision>``.

    Parameters
    ----------
    lot, serial : str
        Lot and serial names (never containing "/").
    revision : int
        Revision number, from 1.

    Returns
    -------
    str
        The id, e.g. ``CAL/LDEMO-001/AL15-00001/R1``.
    """
    return f"CAL/{lot}/{serial}/R{int(revision)}"


def statement(res):
    """What a certificate states: results.json without its id and software fields.

    Kept: values, uncertainties, verdicts, flags and notes, the inputs (names
    and sha256), the configuration hash (test programme, limits, decision rule,
    uncertainty settings: the method), the method texts.  Removed: ``certificate_id``,
    ``revision``, ``supersedes`` and ``provenance.software_version`` /
    ``templates_sha256`` / ``code_sha256`` (docs/certificates.md, "The statement").

    Parameters
    ----------
    res : dict
        A results.json document.

    Returns
    -------
    dict
        A new dict (``res`` is not changed): the statement.
    """
    body = {k: v for k, v in res.items() if k not in ID_KEYS}
    prov = body.get("provenance")
    if isinstance(prov, dict):
        body["provenance"] = {k: v for k, v in prov.items() if k not in SOFTWARE_KEYS}
    return body


def legacy_content_sha256(res, software_version):
    """The content hash of registers before schema 2 (whole provenance, version included).

    Parameters
    ----------
    res : dict
        A results.json document (with a ``provenance`` object).
    software_version : str
        The version that entered the register row, e.g. ``"accelcal 208f052"``.

    Returns
    -------
    str
        sha256 (hex) of ``res`` as that version would have written it.
    """
    body = {k: v for k, v in res.items() if k not in ID_KEYS}
    body["provenance"] = {**body["provenance"], "software_version": software_version}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def content_sha256(res):
    """sha256 (hex) of the statement of a results.json (:func:`statement`).

    Canonical JSON (sorted keys, no whitespace, NaN forbidden), so the hash
    does not depend on the formatting of results.json.

    Parameters
    ----------
    res : dict
        A results.json document.

    Returns
    -------
    str
        sha256 of the statement, 64 hex digits.
    """
    body = statement(res)
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()
