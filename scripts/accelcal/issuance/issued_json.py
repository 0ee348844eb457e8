"""The last stage of results.json, at issue: the statement (templates fingerprint,
signature record) and the ids (certificate id, revision, supersedes).

Key order is part of the bytes of results.json: each stage appends its keys in the
documented order (:mod:`accelcal.science.results_json`).
"""
from __future__ import annotations

from ..science import results_json


# -------------------------------------------------------------------------- stage 3
def statement(results, templates_sha256, signature):
    """What a certificate states: the evaluated results with the templates' fingerprint in
    ``provenance`` and the ``signature`` record (known before signing).

    Returns
    -------
    dict
        The statement (a new dict).

    Parameters
    ----------
    results : dict
        :func:`accelcal.science.results_json.evaluated` result.
    templates_sha256 : str
        sha256 of the certificate's templates.
    signature : dict or None
        The signature record (:func:`accelcal.issuance.cert_signing.signature_record`).
    """
    return {**results, "provenance": {**results["provenance"],
                                      "templates_sha256": templates_sha256},
            "signature": signature}


def with_ids(results, lot, serial, rev, supersedes, version=None):
    """results.json with its id fields in place (and, if given, the issuing version).

    Parameters
    ----------
    results : dict
        The statement.
    lot, serial : str
        Lot and serial names.
    rev : int
        Revision (1, 2, ...).
    supersedes : str or None
        Id of the certificate this one replaces.
    version : str, optional
        Software version that issued the certificate (kept on a restored one).

    Returns
    -------
    dict
        results.json with ``certificate_id``, ``revision`` and ``supersedes`` after the head
        fields (a new dict).
    """
    from .register import certificate_id

    if version is not None:
        results = {**results, "provenance": {**results["provenance"],
                                             "software_version": version}}
    return {**{k: results[k] for k in results_json._HEAD},
            "certificate_id": certificate_id(lot, serial, rev), "revision": rev,
            "supersedes": supersedes,
            **{k: v for k, v in results.items() if k not in results_json._HEAD}}
