"""The checks of a certificate PDF against its register entry that read the PDF itself.

Used by :meth:`accelcal.issuance.register.Register.verify_pdf`: the embedded
results.json, the DCC (``certificate.dcc.xml``, inside the PDF and beside it,
against the entry's ``dcc_sha256``) and the PAdES signature.  Each check is
reported through ``check(name, ok, detail)``.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from .register_ids import content_sha256

#: the DCC's file name, embedded in the PDF and beside it (issue 25)
DCC_NAME = "certificate.dcc.xml"


def _embedded(data, check):
    """(results.json as parsed or None, attachments) of PDF bytes; failures as checks."""
    from . import cert_pdf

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
    return res, att


def _dcc_checks(check, want, att, dcc_path):
    """The DCC embedded in the PDF and the one beside it, against the registered sha256."""
    if DCC_NAME in att:
        got = hashlib.sha256(att[DCC_NAME][0]).hexdigest()
        check("DCC embedded", got == want, f"embedded {DCC_NAME} matches the register"
              if got == want else f"embedded {DCC_NAME} has sha256 {got}, the register "
              f"{want}")
    else:
        check("DCC embedded", False, f"no {DCC_NAME} embedded in the PDF; the register "
              f"records DCC sha256 {want}")
    if dcc_path is None:
        check("DCC file", False, f"no {DCC_NAME} given beside the PDF (PDF given as bytes)")
    elif not Path(dcc_path).is_file():
        check("DCC file", False, f"no {DCC_NAME} beside the PDF ({dcc_path})")
    else:
        got = hashlib.sha256(Path(dcc_path).read_bytes()).hexdigest()
        check("DCC file", got == want, f"{dcc_path} matches the register" if got == want
              else f"{dcc_path} has sha256 {got}, the register {want}")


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


def _content_checks(check, res, entry):
    """The embedded results' content hash and revision against the entry."""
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
