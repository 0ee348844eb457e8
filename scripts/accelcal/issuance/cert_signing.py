"""PAdES signature of the certificate PDF (pyHanko): signing, the signer's identity,
the signature record of results.json, and validation.
"""
from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

from .cert_pdf import _SIGNER, SIGNATURE_FIELD, SIGNED, UNSIGNED, _dates_agree, pdf_version


class SigningError(RuntimeError):
    """The signing key is configured but cannot be used (missing file or passphrase)."""


def signing_config(cfg):
    """The ``signing`` block when a key is configured, else None."""
    s = (cfg or {}).get("signing") or {}
    return s if s.get("pkcs12") else None


def _signer(scfg):
    """(SimpleSigner, identity) of the configured PKCS#12 key, loaded once per process."""
    from pyhanko.sign import signers

    path = Path(scfg["pkcs12"]).expanduser()
    env_name = scfg.get("passphrase_env")
    try:
        key = (str(path.resolve()), env_name, path.stat().st_mtime_ns)
    except OSError as e:
        raise SigningError(f"signing key {path}: {e.strerror}") from None
    if key not in _SIGNER:
        passphrase = None
        if env_name:
            if env_name not in os.environ:
                raise SigningError(f"signing key {path}: the passphrase variable "
                                   f"{env_name} is not set in the environment")
            passphrase = os.environ[env_name].encode()
        try:
            signer = signers.SimpleSigner.load_pkcs12_data(path.read_bytes(), [],
                                                           passphrase=passphrase)
        except ValueError:
            # the passphrase itself is never part of a message
            raise SigningError(f"signing key {path}: cannot be opened (wrong passphrase "
                               f"in {env_name or '(no passphrase_env)'}, or not PKCS#12)"
                               ) from None
        algo = signer.signing_cert.public_key.algorithm
        if algo not in ("rsa", "rsassa_pss"):
            # pyHanko declares ECDSA (P-256/384/521) and EdDSA signatures with the
            # ISO 32002 extension, which raises the file to PDF 2.0: no longer PDF/A-3
            raise SigningError(f"signing key {path}: {algo.upper()} key; PDF/A-3b "
                               "certificates need an RSA key (pyHanko marks ECDSA/EdDSA "
                               "signatures as PDF 2.0)")
        _SIGNER[key] = (signer, certificate_identity(signer.signing_cert.dump()))
    return _SIGNER[key]


def certificate_identity(der):
    """Subject, issuer, serial, validity and sha256 of a DER X.509 certificate."""
    from cryptography import x509

    c = x509.load_der_x509_certificate(der)
    return {"subject": c.subject.rfc4514_string(), "issuer": c.issuer.rfc4514_string(),
            "serial_number": format(c.serial_number, "X"),
            "not_after_utc": c.not_valid_after_utc.strftime("%Y-%m-%dT%H:%M:%SZ"),
            "certificate_sha256": hashlib.sha256(der).hexdigest()}


def signature_level(scfg):
    """PAdES baseline level: B-T with a timestamp server, else B-B."""
    return "PAdES B-T" if scfg.get("timestamp_url") else "PAdES B-B"


def signature_record(cfg):
    """The results.json ``signature`` object (known before the PDF is signed).

    ``{"status": "signed", "level": "PAdES B-B" | "PAdES B-T", "signer": subject,
    "issuer", "serial_number", "not_after_utc", "certificate_sha256"}`` when a key is
    configured, else ``{"status": "unsigned draft", "reason": ...}``.  It holds no
    signing time, so an unchanged rerun keeps the content hash (and the revision).

    Raises
    ------
    SigningError
        A key is configured but cannot be loaded: a fault of the installation, the
        job fails (never a silent unsigned certificate).
    """
    scfg = signing_config(cfg)
    if scfg is None:
        return {"status": UNSIGNED,
                "reason": "no signing key configured (config signing.pkcs12); not valid "
                          "as an issued certificate until signed"}
    ident = _signer(scfg)[1]
    return {"status": SIGNED, "level": signature_level(scfg), "signer": ident["subject"],
            **{k: ident[k] for k in ("issuer", "serial_number", "not_after_utc",
                                     "certificate_sha256")}}


def _timestamper(scfg):
    if not scfg.get("timestamp_url"):
        return None
    from pyhanko.sign.timestamps import HTTPTimeStamper

    return HTTPTimeStamper(scfg["timestamp_url"], timeout=scfg.get("timestamp_timeout_s", 10))


def sign_pdf(pdf, cfg, reason=None, timestamper=None, attempts=3):
    """PAdES-sign PDF bytes with the configured key (incremental update, PDF/A kept).

    pyHanko rewrites the XMP packet with ``pdf:Producer`` = its own name
    (``pyHanko <version>``) and appends that name to the Info ``/Producer``;
    PDF/A requires both equal.  Before signing, in the same incremental update,
    the Info ``/Producer`` is set to exactly that name, so both say the program
    that wrote the signed revision (the unsigned revision inside keeps
    WeasyPrint's).  Both modification dates are pyHanko's clock: on the rare
    second boundary between its two reads the result is signed again.

    Parameters
    ----------
    pdf : bytes
        The rendered PDF/A-3b certificate.
    cfg : dict
        Configuration with a ``signing`` block (:func:`signing_config`).
    timestamper : pyhanko TimeStamper, optional
        Overrides ``signing.timestamp_url`` (tests use a local one).

    Returns
    -------
    bytes
    """
    from pyhanko.pdf_utils import generic
    from pyhanko.pdf_utils.incremental_writer import IncrementalPdfFileWriter
    from pyhanko.pdf_utils.metadata.model import VENDOR
    from pyhanko.sign import fields, signers

    scfg = signing_config(cfg)
    signer, ident = _signer(scfg)
    ts = timestamper if timestamper is not None else _timestamper(scfg)
    meta = signers.PdfSignatureMetadata(
        field_name=SIGNATURE_FIELD, subfilter=fields.SigSeedSubFilter.PADES,
        md_algorithm="sha256", reason=reason, name=ident["subject"],
        location=(cfg.get("laboratory") or {}).get("name"))
    for _ in range(attempts):
        w = IncrementalPdfFileWriter(io.BytesIO(pdf), strict=False)
        info_ref = w.trailer.raw_get("/Info")
        info_ref.get_object()["/Producer"] = generic.TextStringObject(VENDOR)
        w.mark_update(info_ref)
        out = signers.sign_pdf(w, meta, signer=signer, timestamper=ts).getvalue()
        if pdf_version(out) != pdf_version(pdf):
            raise SigningError(f"signing changed the PDF version to {pdf_version(out)}: "
                               "no longer PDF/A-3b")
        if _dates_agree(out):
            return out
    raise SigningError("the Info and XMP modification dates of the signed PDF differ")


def validate_signatures(pdf, trust_der=None):
    """Validate every signature of a PDF with pyHanko's validator.

    Parameters
    ----------
    pdf : bytes or path
    trust_der : list of bytes, optional
        DER certificates to trust as roots.  Default: each signature's own signer
        certificate (integrity and the signer's key are checked; *who* the signer
        is must then be checked by the caller, e.g. against the certificate
        sha256 recorded in results.json).

    Returns
    -------
    list of dict
        One per signature: ``field``, ``intact``, ``valid``, ``trusted``,
        ``coverage`` (pyHanko's ``SignatureCoverageLevel`` name), ``signer``
        (:func:`certificate_identity`), ``timestamp`` (bool: a signature
        timestamp token is present and valid), ``signing_time`` (ISO or None),
        ``ok`` (intact, valid, trusted and covering the entire file).
    """
    from asn1crypto import x509 as ax509
    from pyhanko.pdf_utils.reader import PdfFileReader
    from pyhanko.sign.validation import validate_pdf_signature
    from pyhanko.sign.validation.settings import KeyUsageConstraints
    from pyhanko_certvalidator import ValidationContext

    data = pdf if isinstance(pdf, (bytes, bytearray)) else Path(pdf).read_bytes()
    reader = PdfFileReader(io.BytesIO(data), strict=False)
    out = []
    for sig in reader.embedded_signatures:
        cert = sig.signer_cert
        roots = ([ax509.Certificate.load(d) for d in trust_der] if trust_der
                 else [cert])
        vc = ValidationContext(trust_roots=roots, allow_fetching=False)
        st = validate_pdf_signature(sig, vc, key_usage_settings=KeyUsageConstraints(
            key_usage={"non_repudiation"}))
        ts = st.timestamp_validity
        cov = st.coverage.name if st.coverage is not None else None
        out.append({"field": sig.field_name, "intact": bool(st.intact),
                    "valid": bool(st.valid), "trusted": bool(st.trusted), "coverage": cov,
                    "signer": certificate_identity(cert.dump()),
                    "timestamp": bool(ts is not None and ts.intact and ts.valid),
                    "signing_time": st.signer_reported_dt.isoformat()
                    if st.signer_reported_dt else None,
                    "ok": bool(st.intact and st.valid and st.trusted
                               and cov == "ENTIRE_FILE")})
    return out
