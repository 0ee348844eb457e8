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
    ``provenance`` and the ``signature`` record (known before signing)."""
    return {**results, "provenance": {**results["provenance"],
                                      "templates_sha256": templates_sha256},
            "signature": signature}


def with_ids(results, lot, serial, rev, supersedes, version=None):
    """results.json with its id fields in place (and, if given, the issuing version)."""
    from .register import certificate_id

    if version is not None:
        results = {**results, "provenance": {**results["provenance"],
                                             "software_version": version}}
    return {**{k: results[k] for k in results_json._HEAD},
            "certificate_id": certificate_id(lot, serial, rev), "revision": rev,
            "supersedes": supersedes,
            **{k: v for k, v in results.items() if k not in results_json._HEAD}}
